/*
 * main.c -- the rig firmware's application: the core (core/heli_fw.h) driven by a board
 * (app/board.h, core/hal.h).  Board-independent: the same file runs on the PIL board under QEMU
 * and on a lab's own board.
 *
 * One main loop, no work in interrupts (they only count ticks and move bytes), so the core is
 * never reentered:
 *   - each sample tick, first: the board latches the readings (hal_read_encoders),
 *     heli_fw_on_sample() runs, the motors get the core's voltages, the core's frames go out;
 *   - then every frame the host link decoded goes to heli_fw_on_frame() (a few bytes' worth a
 *     pass, so a flood of garbage on the line delays samples by no more than that);
 *   - otherwise the processor sleeps until the next interrupt.
 * A tick the loop could not serve in time (the board held off longer than a period) is served
 * late, in order, so the rig's sample count stays the tick count (as the Python rig's advance()
 * catches up); more than MAX_CATCH_UP behind, the missed ones are skipped and counted.
 *
 * The configuration is compiled in: rig_config.h, generated from a rig file into the build folder
 * (app/rig_config_default.h when none is given; docs/firmware.md).
 */
#include <stdint.h>

#include "board.h"
#include "hal.h"
#include "heli_fw.h"
#include "rig_config.h"

#define MAX_CATCH_UP 50u   /* samples: 50 ms at 1 kHz, the watchdog's time */

typedef struct {
    heli_fw fw;
    uint32_t done;          /* ticks served */
    uint16_t applied_seq;   /* MotorCommand.seq of the last applied command */
    uint32_t late;          /* samples served after the next tick had come */
    uint32_t skipped;       /* ticks never served (more than MAX_CATCH_UP behind) */
} app_state;

/* After the core ran: the motors get its voltages, its frames go out. */
static void outputs(heli_fw *fw)
{
    heli_fw_frame f;
    hal_set_motors_mv(heli_fw_motor_mv(fw, 0), heli_fw_motor_mv(fw, 1));
    while (heli_fw_pop_frame(fw, &f))
        hal_send_frame(&f);
}

static void host_frames(app_state *a)
{
    heli_fw_frame f;
    uint32_t rejected;
    while (board_host_frame(&f)) {
        const heli_fw_verdict v = heli_fw_on_frame(&a->fw, f.id, f.data, f.len, hal_time_us());
        if (v == HELI_V_APPLIED)
            a->applied_seq = (uint16_t)heli_fw_rx_info_get(&a->fw)->c;
        outputs(&a->fw);
    }
    rejected = board_host_rejected();
    if (rejected) {
        heli_fw_count_rejected(&a->fw, rejected);
        outputs(&a->fw);
    }
}

static void sample(app_state *a, uint32_t tick, int late)
{
    heli_fw_inputs in;
    board_sample_info info;
    info.sample = tick - 1u;
    info.applied_seq = a->applied_seq;
    info.armed = heli_fw_armed(&a->fw);
    info.fault = heli_fw_fault(&a->fw);
    info.late = (uint8_t)late;
    board_sample_begin(&info);
    in.fresh = (uint8_t)hal_read_encoders(in.counts);
    hal_read_current_ma(in.current_ma);
    in.publish_us = hal_time_us();
    heli_fw_on_sample(&a->fw, tick * (uint32_t)HELI_SAMPLE_PERIOD_US, &in);
    outputs(&a->fw);
}

int main(void)
{
    static app_state a;     /* static storage: the stack stays small */
    static const heli_fw_config cfg = HELI_FW_CONFIG_INIT;
    if (board_init(HELI_SAMPLE_PERIOD_US) != 0 || heli_fw_init(&a.fw, &cfg) != 0)
        board_halt(1);
    hal_set_motors_mv(0, 0);
    for (;;) {
        uint32_t behind = board_ticks() - a.done;
        if (behind > 0u) {
            if (behind > MAX_CATCH_UP) {
                a.skipped += behind - 1u;
                a.done += behind - 1u;
                behind = 1u;
            }
            a.done++;
            if (behind > 1u)
                a.late++;
            sample(&a, a.done, behind > 1u);
        }
        /* the host's frames: a bounded number of bytes a call (board_host_frame), so a line flooded
           with bytes that make no frame never keeps a due sample waiting */
        host_frames(&a);
        if (board_ticks() == a.done)
            board_idle(a.done);
    }
}
