/*
 * board.h -- what the application's main loop (app/main.c) needs from a board, besides the
 * core's I/O in core/hal.h: power-on, the sample interrupt's count, frames from the host, sleep.
 *
 * A board directory (firmware/board/<name>/) implements this and hal.h; the application and the
 * core never see a register.  On a lab's board the encoder counters are latched at the sample
 * instant (timer capture) and read back at once; on the PIL board (lm3s6965evb under QEMU) a
 * plant process answers them over UART1 -- the application cannot tell the difference.
 */
#ifndef HELI_BOARD_H
#define HELI_BOARD_H

#include <stdint.h>

#include "heli_fw.h"

/* Power-on: the host link, the plant link or the encoder/PWM peripherals, and the sample interrupt
   every sample_period_us.  0, or -1 when the board's timer cannot make that period. */
int board_init(uint32_t sample_period_us);

/* Sample interrupts since board_init (wraps at 2^32).  Tick n is at n * sample_period_us. */
uint32_t board_ticks(void);

/* The next frame decoded from the host link: 1 with *f filled, 0 when none is waiting. */
int board_host_frame(heli_fw_frame *f);

/* Frames the host link rejected below the core since the last call (garbage, bad CRC, overflow). */
uint32_t board_host_rejected(void);

/* What the sample about to be read is, for the board: its number, whether it runs late
   (a later tick already came), and the rig's state (for an observer of the motors: the PIL
   plant logs it beside the voltages; a real board ignores it). */
typedef struct {
    uint32_t sample;        /* its number: 0 the first after power-on, due at tick sample + 1 */
    uint16_t applied_seq;   /* MotorCommand.seq of the last applied command */
    uint8_t armed;
    uint8_t fault;          /* RigStatus fault code */
    uint8_t late;           /* 1: the application served this tick after the next one had come */
} board_sample_info;
void board_sample_begin(const board_sample_info *info);

/* Sleep until an interrupt, unless a tick after seen_ticks or a host byte is already waiting. */
void board_idle(uint32_t seen_ticks);

/* Motors to 0 V and the processor parked: the board's safe stop when the firmware cannot go on
   (a bad configuration, an unexpected exception).  Never returns. */
void board_halt(uint8_t why) __attribute__((noreturn));

#endif /* HELI_BOARD_H */
