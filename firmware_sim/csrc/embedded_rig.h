/* The embedded rig's sample path in C: the compiled plant, the encoders and the C firmware core,
 * one call for every sample up to the host's time.
 *
 * firmware_sim.firmware.RigFirmware runs a sample in Python: it steps the plant, quantises its angles
 * as the encoders do, hands the counts to the core, takes its frames and logs the sample.  With the
 * compiled plant and the C core each of those is a call across cffi, and their glue cost more than
 * the plant and the rules together.  er_run does the same, operation for operation (the same
 * doubles, the same counts, the same log text), for as many samples as are due, so a lockstep
 * flight pays one call a host tick.  What the glue does that this does not (injected plant faults,
 * encoder faults, stalls, silences: see firmware_sim.c_rig) stays on the Python path.
 *
 * Purely reactive: time passed in, no heap, no globals, fixed-size buffers.  The plant and the core
 * are the caller's (heli_plant/csrc, firmware/core), passed as void * so that their cffi bindings
 * stay their own.
 */
#ifndef EMBEDDED_RIG_H
#define EMBEDDED_RIG_H

#include <stddef.h>
#include <stdint.h>

#define ER_MAX_DISTURBANCES 16
#define ER_FRAME_BYTES 12              /* sizeof(heli_fw_frame): id u16, len u8, data[8], padding */
#define ER_MAX_FRAMES 64
#define ER_FRAMES_BYTES 768            /* ER_MAX_FRAMES * ER_FRAME_BYTES */
#define ER_LOG_BYTES 131072
#define ER_LOG_LINE_MAX 2048           /* longer than any line the log's format can make */

#define ER_RX_BYTES 65536
#define ER_RX_LINE_MAX 512             /* longer than any rx log row (names are < ER_NAME_LEN) */
#define ER_NAMES 32
#define ER_NAME_LEN 24
#define ER_RX_FULL 0x100               /* or-ed into er_frame's verdict: take rx_log before the next frame */
#define ER_FRAMES 0x200                /* or-ed into er_frame's verdict: frames[] holds frames to take */

/* what er_run returns */
#define ER_DONE 0        /* every sample due has run */
#define ER_MORE 1        /* stopped for room (frames or log) or after the sample that made a log flush due
                            (log_rows >= log_flush_rows): take them, call again */
#define ER_PLANT 2       /* the plant refused sample ``k``'s step: its code and inputs in fail_* */
#define ER_COUNTS 3      /* sample ``k``'s angles past what an encoder count can hold (Python's floor raises) */

/* One disturbance of the injection (firmware_sim.injection.Injection.disturbance's table). */
typedef struct {
    int32_t axis;        /* 0 elevation, 1 pitch */
    int32_t kind;        /* 2 sine, otherwise a constant */
    double start, stop, amp, omega, phase;
} er_disturbance;

typedef struct {
    /* set up once */
    double sample_period;          /* s */
    double us_per_sample;          /* 1e6 / rate (not rounded: sample k is at round(k * this) us) */
    int32_t elevation_sign;
    double eps0, offset_e, offset_p;   /* rad: the power-on elevation, the encoders' offsets */
    int32_t cpr[3];                /* counts per revolution: elevation, pitch, travel */
    int32_t v_limit_mv;
    double v_limit;                /* V: what the clamp's mV stand for exactly */
    double volt_lsb;               /* V per mV of the wire */
    uint32_t log_on;               /* rig_log.csv rows formatted (0: no log) */
    uint32_t log_flush_rows;       /* rows between two takes of the log (>= 1) */
    uint32_t n_disturbances;
    er_disturbance dist[ER_MAX_DISTURBANCES];
    /* state: the rig's while this path runs (RigFirmware reads them here; it writes the voltages when its
     * Python code takes a frame or stops the motors) */
    int64_t k;                     /* the next sample */
    double v_front, v_back;        /* V on the motors now (from the core's mV) */
    /* out: taken by the caller after each call */
    uint32_t n_frames;
    uint8_t frames[ER_FRAMES_BYTES];
    uint32_t log_len, log_rows;
    char log[ER_LOG_BYTES];
    int32_t fail_code;
    double fail_v_front, fail_v_back, fail_dt, fail_d_eps, fail_d_rho;
    /* the received frames' log (RigLog.received's rows), set up once: its names, by id and by verdict */
    uint32_t rx_log_on;
    uint32_t n_frame_names;
    uint16_t frame_name_id[ER_NAMES];
    char frame_name[ER_NAMES][ER_NAME_LEN];
    char unknown_name[ER_NAME_LEN];
    uint32_t n_verdicts;
    char verdict_name[ER_NAMES][ER_NAME_LEN];
    uint16_t motor_command_id;     /* its row gives volts for a and b unless rejected */
    int32_t verdict_rejected, verdict_foreign;   /* foreign: no row */
    uint32_t rx_len;
    char rx_log[ER_RX_BYTES];
} er_rig;

/* Run every sample k >= rig->k with round(k * us_per_sample) <= now_us on ``plant`` (hp_plant *) and
 * ``fw`` (heli_fw *): the plant stepped for k > 0 (disturbances on when ``inj_active``, their clock
 * ``t - inj_t0``), the encoders read, the core's sample, its frames appended to frames[], a log row
 * appended to log[] when log_flush_rows > 0.  ER_DONE, ER_MORE or ER_PLANT. */
int er_run(er_rig *rig, void *fw, void *plant, int64_t now_us, int32_t inj_active, double inj_t0);

/* One frame from the host (``len`` <= 8, ``id`` <= 0x7FF) at ``now_us`` (``t_s`` the same time in s, for the
 * log), after the samples due then (RigFirmware.receive; the log row's sample is ``k``, the next): the core's
 * verdict; its frames appended to frames[], the motor voltages updated, a row appended to rx_log when
 * rx_log_on and the verdict is not foreign.  The verdict, or-ed with ER_RX_FULL when rx_log has no room left
 * for another row (take it first) and with ER_FRAMES when frames[] is not empty. */
int er_frame(er_rig *rig, void *fw, uint16_t id, const uint8_t *data, uint8_t len, int64_t now_us, double t_s);

/* printf's "%.<digits>f" (digits 0..7) of x into out (room >= 40 for the fast path): the formatter of the log
 * rows, for the tests to hold to Python's %; the length written. */
int er_format_fixed(char *out, size_t room, double x, int digits);

#endif
