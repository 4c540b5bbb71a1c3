/*
 * heli_fw.h -- the 3-DOF helicopter rig's firmware rules, portable C99.
 *
 * The same rules as firmware_sim/rules.py (the Python firmware), decision for
 * decision; drivers/heli_rig.dbc is the wire.  The core is purely reactive, like
 * OpenCyphal's libcanard: it has no clock, no heap, no globals and touches no
 * register.  The board's glue (hal.h) calls it:
 *
 *   - heli_fw_on_frame()  for every frame from the host (the RX interrupt or a
 *                         main-loop poll of the UART/CAN decoder);
 *   - heli_fw_on_sample() once per rig sample (SysTick / a timer), with the
 *                         encoder counts read for that sample;
 *   - after either: heli_fw_pop_frame() until it returns 0 (frames to send), and
 *                   heli_fw_motor_mv() (the voltages to put on the amplifiers).
 *
 * Time is integer microseconds from any origin, wrapping at 2^32 (71.6 min):
 * every comparison is a wrap-safe signed difference, so only differences
 * under 2^31 us (35 min) are meaningful -- far above every period here.
 * Voltages are wire millivolts (int), encoder positions counts (int32,
 * wrap-safe differences); there is no floating point anywhere in the core.
 * All thresholds come precomputed in integers in heli_fw_config (the Python
 * side computes them from a rig file: firmware_sim/rules.py, core_config()).
 *
 * Build: heli_fw.c packs and unpacks its frames with the codec cantools
 * generates from the DBC, so compile it with firmware/codec/heli_rig.c and
 * -Ifirmware/codec (announced in "firmware API:" commit 7a3721f).
 *
 * API stability: names here are kept; additions only.  A change is announced
 * in this comment and in a commit message starting "firmware API:".
 */
#ifndef HELI_FW_H
#define HELI_FW_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* --- protocol constants (drivers/protocol.py, drivers/heli_rig.dbc) ------- */
#define HELI_ID_ESTOP          0x001u
#define HELI_ID_ENABLE         0x020u
#define HELI_ID_MOTOR_COMMAND  0x100u
#define HELI_ID_HOST_HEARTBEAT 0x110u
#define HELI_ID_ENCODERS       0x200u
#define HELI_ID_RIG_STATUS     0x300u
#define HELI_ID_RIG_HEARTBEAT  0x310u
#define HELI_MAX_PAYLOAD       8u

#define HELI_ESTOP_MAGIC       0xE5u
#define HELI_ENABLE_KEY        0xA5u
#define HELI_CMD_DISARM        0u
#define HELI_CMD_ARM           1u
#define HELI_CMD_RESET         2u
#define HELI_HOST_FLYING       1u

/* RigStatus flag bits */
#define HELI_FLAG_ARMED           0x01u
#define HELI_FLAG_WATCHDOG        0x02u
#define HELI_FLAG_ESTOP           0x04u
#define HELI_FLAG_ELEVATION_LIMIT 0x08u
#define HELI_FLAG_PITCH_LIMIT     0x10u
#define HELI_FLAG_CLAMPED         0x20u
#define HELI_FLAG_SECOND_SENDER   0x40u

/* RigStatus fault codes (the DBC's VAL_ table) */
#define HELI_FAULT_NONE           0u
#define HELI_FAULT_WATCHDOG       1u
#define HELI_FAULT_ESTOP          2u
#define HELI_FAULT_BAD_COMMAND    3u
#define HELI_FAULT_ENCODER        4u
#define HELI_FAULT_OVERCURRENT    5u
#define HELI_FAULT_SECOND_SENDER  6u
#define HELI_FAULT_ENCODER_SILENT 7u  /* no fresh encoder reading for silent_samples samples */

/* --- fixed sizes and rule constants ---------------------------------------- */
#define HELI_SEQ_WINDOW        32u      /* MotorCommand.seq applied when 1..32 ahead */
#define HELI_RING              256u     /* sample publish times kept for RigStatus.latency */
#define HELI_SECOND_SENDER_EVIDENCE 3u  /* foreign drops, each after an applied command */
#define HELI_SECOND_SENDER_SPAN_US 500000u /* evidence further apart than this does not add up */
#define HELI_OUT_QUEUE         16u      /* output frames held between pops (a sample makes <= 3) */

/* What the core did with one received frame (rig_rx.csv's verdict column). */
typedef enum {
    HELI_V_FOREIGN = 0,     /* a rig-to-host frame seen on a shared bus: ignored, not logged */
    HELI_V_REJECTED,        /* unknown id / wrong length / bad key or magic */
    HELI_V_DISARMED,        /* MotorCommand while disarmed (0 V held) */
    HELI_V_DUPLICATE,       /* the last applied MotorCommand again, byte for byte */
    HELI_V_BEHIND,          /* counter at or up to 32 behind the last applied, new content */
    HELI_V_OUT_OF_WINDOW,   /* counter more than 32 ahead or behind */
    HELI_V_SECOND_SENDER,   /* this dropped command latched second_sender */
    HELI_V_BAD_COMMAND,     /* of the armed sequence, naming a sample not yet published: latched */
    HELI_V_APPLIED,
    HELI_V_HEARTBEAT,       /* a host heartbeat that fed nothing */
    HELI_V_HEARTBEAT_FED,
    HELI_V_ARM_REFUSED,     /* arm while a fault is latched */
    HELI_V_ALREADY_ARMED,   /* arm while armed: a fresh sequence window */
    HELI_V_ARMED,
    HELI_V_RESET,
    HELI_V_ESTOP,
    HELI_V_COUNT
} heli_fw_verdict;

/* Settings, all integers, precomputed by whoever configures the board. */
typedef struct {
    uint32_t watchdog_us;          /* armed with nothing feeding it this long -> trip */
    uint32_t status_period_us;     /* RigStatus period (also sent at once on a change) */
    uint32_t heartbeat_period_us;  /* RigHeartbeat period */
    int32_t  v_limit_mv;           /* |command| clamp, mV (<= 24000) */
    int32_t  limit_lo[2];          /* elevation, pitch counts at or below which the limit flag is set */
    int32_t  limit_hi[2];          /* ... at or above which it is set */
    int32_t  enc_step[3];          /* most counts an encoder (elevation, pitch, travel) may move in one
                                      sample; a fresh reading further from the last fresh one than this
                                      times the samples between them latches HELI_FAULT_ENCODER */
    int32_t  overcurrent_ma;       /* a motor's current above this ... */
    uint32_t overcurrent_us;       /* ... for this long latches HELI_FAULT_OVERCURRENT */
    uint32_t silent_samples;       /* this many samples in a row without a fresh encoder reading latch
                                      HELI_FAULT_ENCODER_SILENT (0: never) */
} heli_fw_config;

/* One sample's readings, as the board's HAL got them. */
typedef struct {
    int32_t  counts[3];     /* quadrature counters: elevation, pitch, travel (any wrap, 32-bit) */
    uint8_t  fresh;         /* 1: counts were read this sample; 0: the encoder interface did not
                               answer (counts ignored, the last ones are published again) */
    int32_t  current_ma[2]; /* motor current sense, front and back, mA (magnitude); 0 if none */
    uint32_t publish_us;    /* when this sample's frames go out (RigStatus.latency's origin); a
                               board sets it to the sample's time; a simulator catching up later */
} heli_fw_inputs;

/* One output frame. */
typedef struct {
    uint16_t id;
    uint8_t  len;
    uint8_t  data[HELI_MAX_PAYLOAD];
} heli_fw_frame;

/* The counters of firmware_sim's RigCounters, same names, same meaning. */
typedef struct {
    uint32_t rx, tx, rejected, replayed, duplicates, behind, out_of_window, second_senders,
             bad_commands, encoder_faults, overcurrents, encoder_silences, applied, clamped,
             ignored_disarmed, heartbeats, heartbeat_feeds, foreign, arms, arm_refused, disarms,
             resets, watchdog_trips, estops, samples, tx_dropped;
} heli_fw_counters;

/* The values of the last received frame, for the board's or the host's log. */
typedef struct {
    int32_t a, b, c, d;   /* Motor: v_front mV, v_back mV (clamped when applied), seq, sample_ref;
                             Enable: command, key, seq; HostHeartbeat: counter, state;
                             EStop: magic, reason; rejected unknown frame: its length */
} heli_fw_rx_info;

/* The whole firmware state.  Opaque in spirit: read it through the accessors. */
typedef struct {
    heli_fw_config cfg;
    heli_fw_counters cnt;
    heli_fw_rx_info rx_info;
    /* state */
    uint8_t armed, watchdog_tripped, estop_latched, clamping, second_sender;
    uint8_t latched_fault;            /* bad_command, encoder, overcurrent or encoder_silent */
    uint8_t limit_flags;
    uint8_t have_seq, have_hb, applied_since_foreign, have_foreign, started, have_prev;
    uint16_t last_seq, applied_seq, last_hb, latency_us, hb_counter;
    uint8_t last_payload[8];
    int32_t cmd_mv[2];                /* last MotorCommand received (applied or not) */
    int32_t motor_mv[2];              /* what the motors get */
    uint32_t foreign_score;
    uint32_t t_foreign, t_feed, next_status, next_hb;
    uint32_t oc_since[2];
    uint8_t oc_on[2];
    uint32_t silent_run;              /* samples in a row without a fresh reading */
    int32_t prev[3];                  /* the previous fresh reading */
    uint32_t k;                       /* index of the next sample */
    int32_t sent_state;               /* flags | fault << 8 of the last RigStatus, -1 none */
    uint32_t ring[HELI_RING];         /* publish time of sample k at [k % HELI_RING] */
    heli_fw_frame out[HELI_OUT_QUEUE];
    uint8_t out_head, out_len;
} heli_fw;

/* Power-on.  0 on success, -1 if a setting is impossible (a zero period, a negative limit). */
int heli_fw_init(heli_fw *fw, const heli_fw_config *cfg);

/* One frame from the host at time now_us.  Never fails on what the host sends (any id, any
   len <= 8; longer is rejected).  Returns what it did; the frame's values in heli_fw_rx_info(). */
heli_fw_verdict heli_fw_on_frame(heli_fw *fw, uint16_t id, const uint8_t *data, uint8_t len,
                                 uint32_t now_us);

/* Frames a transport dropped below the core as not understood (garbage bytes, bad CRC). */
void heli_fw_count_rejected(heli_fw *fw, uint32_t n);

/* Sample k at time t_us: watchdog, limit flags, overcurrent, encoder checks, Encoders frame,
   RigStatus and RigHeartbeat when due.  Call at the rig's fixed sample rate. */
void heli_fw_on_sample(heli_fw *fw, uint32_t t_us, const heli_fw_inputs *in);

/* Motors to 0 V and disarmed from outside the protocol (the process or board is going down, a
   plant model failed); count_disarm 1 counts it in counters.disarms if armed.  Queues a RigStatus
   if that changed the state. */
void heli_fw_stop_motors(heli_fw *fw, int count_disarm);

/* Next output frame into *out: 1, or 0 when the queue is empty. */
int heli_fw_pop_frame(heli_fw *fw, heli_fw_frame *out);

/* Added (no name changed): the same as heli_fw_on_sample with the inputs as plain arguments, and the
   queue taken into out[] (room for cap frames) in one call; the number of frames taken.  For a caller
   that pays per call and per field (the host's cffi binding); a board uses the two above. */
unsigned heli_fw_sample_take(heli_fw *fw, uint32_t t_us, int32_t elevation, int32_t pitch, int32_t travel,
                             uint8_t fresh, int32_t current_front_ma, int32_t current_back_ma,
                             uint32_t publish_us, heli_fw_frame *out, unsigned cap);
/* Every queued frame into out[] (room for cap), in order; how many. */
unsigned heli_fw_take(heli_fw *fw, heli_fw_frame *out, unsigned cap);

/* The voltage on motor i (0 front, 1 back), mV. */
int32_t heli_fw_motor_mv(const heli_fw *fw, unsigned i);
/* The last MotorCommand's voltage i as received (before the clamp, applied or not), mV. */
int32_t heli_fw_command_mv(const heli_fw *fw, unsigned i);
/* RigStatus flags and fault as they are now. */
uint8_t heli_fw_flags(const heli_fw *fw);
uint8_t heli_fw_fault(const heli_fw *fw);
uint8_t heli_fw_armed(const heli_fw *fw);
/* The counters (live, never reset). */
const heli_fw_counters *heli_fw_counters_get(const heli_fw *fw);
/* The last received frame's values. */
const heli_fw_rx_info *heli_fw_rx_info_get(const heli_fw *fw);
/* Index of the last sample run (-1 before the first, as int64 to keep it signed). */
int64_t heli_fw_last_sample(const heli_fw *fw);

#ifdef __cplusplus
}
#endif
#endif /* HELI_FW_H */
