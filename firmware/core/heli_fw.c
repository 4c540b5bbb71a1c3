/*
 * heli_fw.c -- the rig's rules (see heli_fw.h), the same as firmware_sim/rules.py.
 *
 * Written to be read beside rules.py: the same order of checks, the same names.
 * Frames are packed and unpacked by the codec cantools generates from
 * drivers/heli_rig.dbc (firmware/codec/heli_rig.c, raw integer signals: no
 * floating point), so the DBC stays the one source of the wire layout.
 */
#include "heli_fw.h"

#include <string.h>

#include "heli_rig.h"

#define LEN_ESTOP 2u
#define LEN_ENABLE 4u
#define LEN_MOTOR 8u
#define LEN_HOST_HB 4u

/* --- little helpers --------------------------------------------------------- */

/* a - b of two 32-bit us clocks, as a signed difference (wrap-safe) */
static int32_t sdiff(uint32_t a, uint32_t b)
{
    uint32_t d = a - b;
    return (d & 0x80000000u) ? -(int32_t)(~d) - 1 : (int32_t)d;
}

static int is_rig_to_host(uint16_t id)
{
    return id == HELI_ID_ENCODERS || id == HELI_ID_RIG_STATUS || id == HELI_ID_RIG_HEARTBEAT;
}

/* the exact payload length of a host-to-rig frame, 0 for any other id */
static uint8_t host_len(uint16_t id)
{
    switch (id) {
    case HELI_ID_ESTOP: return LEN_ESTOP;
    case HELI_ID_ENABLE: return LEN_ENABLE;
    case HELI_ID_MOTOR_COMMAND: return LEN_MOTOR;
    case HELI_ID_HOST_HEARTBEAT: return LEN_HOST_HB;
    default: return 0u;
    }
}

/* 1..HELI_SEQ_WINDOW ahead of last, modulo 2^16 */
static int in_window(uint16_t now, uint16_t last)
{
    uint16_t d = (uint16_t)(now - last);
    return d != 0u && d <= HELI_SEQ_WINDOW;
}

/* --- state as RigStatus reports it --------------------------------------------- */

uint8_t heli_fw_flags(const heli_fw *fw)
{
    uint8_t f = fw->limit_flags;
    if (fw->armed) f |= HELI_FLAG_ARMED;
    if (fw->watchdog_tripped) f |= HELI_FLAG_WATCHDOG;
    if (fw->estop_latched) f |= HELI_FLAG_ESTOP;
    if (fw->clamping) f |= HELI_FLAG_CLAMPED;
    if (fw->second_sender) f |= HELI_FLAG_SECOND_SENDER;
    return f;
}

uint8_t heli_fw_fault(const heli_fw *fw)
{
    if (fw->estop_latched) return HELI_FAULT_ESTOP;
    if (fw->watchdog_tripped) return HELI_FAULT_WATCHDOG;
    if (fw->second_sender) return HELI_FAULT_SECOND_SENDER;
    return fw->latched_fault;
}

static int32_t state_word(const heli_fw *fw)
{
    return (int32_t)heli_fw_flags(fw) | ((int32_t)heli_fw_fault(fw) << 8);
}

/* --- output queue ---------------------------------------------------------------- */

static heli_fw_frame *emit(heli_fw *fw, uint16_t id, uint8_t len)
{
    heli_fw_frame *f;
    if (fw->out_len >= HELI_OUT_QUEUE) {
        fw->cnt.tx_dropped++;
        return NULL;
    }
    f = &fw->out[(fw->out_head + fw->out_len) % HELI_OUT_QUEUE];
    fw->out_len++;
    f->id = id;
    f->len = len;
    fw->cnt.tx++;
    return f;
}

static void status(heli_fw *fw)
{
    uint8_t flags = heli_fw_flags(fw);
    uint8_t fault = heli_fw_fault(fw);
    heli_fw_frame *f;
    fw->sent_state = (int32_t)flags | ((int32_t)fault << 8);
    f = emit(fw, HELI_ID_RIG_STATUS, HELI_RIG_RIG_STATUS_LENGTH);
    if (f != NULL) {
        struct heli_rig_rig_status_t m;
        m.armed = (uint8_t)((flags & HELI_FLAG_ARMED) != 0u);
        m.watchdog_tripped = (uint8_t)((flags & HELI_FLAG_WATCHDOG) != 0u);
        m.estop_latched = (uint8_t)((flags & HELI_FLAG_ESTOP) != 0u);
        m.elevation_limit = (uint8_t)((flags & HELI_FLAG_ELEVATION_LIMIT) != 0u);
        m.pitch_limit = (uint8_t)((flags & HELI_FLAG_PITCH_LIMIT) != 0u);
        m.clamped = (uint8_t)((flags & HELI_FLAG_CLAMPED) != 0u);
        m.second_sender = (uint8_t)((flags & HELI_FLAG_SECOND_SENDER) != 0u);
        m.flags_reserved = 0u;
        m.fault = fault;
        m.applied_seq = fw->applied_seq;
        m.latency = fw->latency_us;
        m.rejected = (uint8_t)(fw->cnt.rejected & 0xFFu);
        m.replayed = (uint8_t)(fw->cnt.replayed & 0xFFu);
        (void)heli_rig_rig_status_pack(f->data, &m, sizeof f->data);
    }
}

static void status_if_changed(heli_fw *fw)
{
    if (state_word(fw) != fw->sent_state) status(fw);
}

static void zero(heli_fw *fw)
{
    fw->motor_mv[0] = 0;
    fw->motor_mv[1] = 0;
    fw->clamping = 0u;
}

/* a latched fault: motors to 0 V at once, disarmed, arming refused until a reset */
static void latch(heli_fw *fw, uint8_t code)
{
    if (fw->latched_fault == HELI_FAULT_NONE) fw->latched_fault = code;
    fw->armed = 0u;
    zero(fw);
}

static void new_window(heli_fw *fw)
{
    fw->have_seq = 0u;
    fw->have_hb = 0u;
    fw->foreign_score = 0u;
    fw->applied_since_foreign = 0u;
    fw->have_foreign = 0u;
}

/* --- public: setup, accessors ------------------------------------------------------- */

int heli_fw_init(heli_fw *fw, const heli_fw_config *cfg)
{
    if (fw == NULL || cfg == NULL) return -1;
    if (cfg->watchdog_us == 0u || cfg->status_period_us == 0u || cfg->heartbeat_period_us == 0u
        || cfg->v_limit_mv <= 0 || cfg->v_limit_mv > 32767 || cfg->enc_step[0] < 0 || cfg->enc_step[1] < 0
        || cfg->enc_step[2] < 0 || cfg->overcurrent_ma < 0 || cfg->watchdog_us > 0x7FFFFFFFu
        || cfg->status_period_us > 0x7FFFFFFFu || cfg->heartbeat_period_us > 0x7FFFFFFFu
        || cfg->overcurrent_us > 0x7FFFFFFFu)
        return -1;
    memset(fw, 0, sizeof *fw);
    fw->cfg = *cfg;
    fw->sent_state = -1;
    return 0;
}

int heli_fw_pop_frame(heli_fw *fw, heli_fw_frame *out)
{
    if (fw->out_len == 0u) return 0;
    *out = fw->out[fw->out_head];
    fw->out_head = (uint8_t)((fw->out_head + 1u) % HELI_OUT_QUEUE);
    fw->out_len--;
    return 1;
}

unsigned heli_fw_take(heli_fw *fw, heli_fw_frame *out, unsigned cap)
{
    unsigned n = 0u;
    while (n < cap && heli_fw_pop_frame(fw, &out[n])) n++;
    return n;
}

int32_t heli_fw_motor_mv(const heli_fw *fw, unsigned i) { return i < 2u ? fw->motor_mv[i] : 0; }

int32_t heli_fw_command_mv(const heli_fw *fw, unsigned i) { return i < 2u ? fw->cmd_mv[i] : 0; }

uint8_t heli_fw_armed(const heli_fw *fw) { return fw->armed; }

const heli_fw_counters *heli_fw_counters_get(const heli_fw *fw) { return &fw->cnt; }

const heli_fw_rx_info *heli_fw_rx_info_get(const heli_fw *fw) { return &fw->rx_info; }

int64_t heli_fw_last_sample(const heli_fw *fw) { return (int64_t)fw->k - 1; }

void heli_fw_count_rejected(heli_fw *fw, uint32_t n)
{
    fw->cnt.rx += n;
    fw->cnt.rejected += n;
}

void heli_fw_stop_motors(heli_fw *fw, int count_disarm)
{
    if (fw->armed && count_disarm) fw->cnt.disarms++;
    fw->armed = 0u;
    zero(fw);
    status_if_changed(fw);
}

static void set_rx(heli_fw *fw, int32_t a, int32_t b, int32_t c, int32_t d)
{
    fw->rx_info.a = a;
    fw->rx_info.b = b;
    fw->rx_info.c = c;
    fw->rx_info.d = d;
}

/* --- host -> rig ----------------------------------------------------------------------- */

/* us from the publish of Encoders sample ref to now; 65535 if not known */
static uint16_t latency(const heli_fw *fw, uint16_t ref, uint32_t now)
{
    uint32_t last, age;
    int32_t us;
    if (fw->k == 0u) return 65535u;
    last = fw->k - 1u;
    age = (uint16_t)((uint16_t)last - ref);
    if (age >= HELI_RING || age > last) return 65535u;
    us = sdiff(now, fw->ring[(last - age) % HELI_RING]);
    if (us < 0) return 0u;
    return us > 65535 ? 65535u : (uint16_t)us;
}

/* a dropped MotorCommand that is not a duplicate: evidence of a second sender (rules.py _foreign) */
static void foreign(heli_fw *fw, int conflict, uint32_t now)
{
    if (!fw->have_foreign || sdiff(now, fw->t_foreign) > (int32_t)HELI_SECOND_SENDER_SPAN_US)
        fw->foreign_score = 0u;
    fw->have_foreign = 1u;
    fw->t_foreign = now;
    if (fw->applied_since_foreign) {
        fw->foreign_score++;
        fw->applied_since_foreign = 0u;
    }
    if (conflict || fw->foreign_score >= HELI_SECOND_SENDER_EVIDENCE) {
        fw->second_sender = 1u;
        fw->armed = 0u;
        zero(fw);
        fw->cnt.second_senders++;
    }
}

/* the whole MotorCommand byte for byte (no memcmp: the core needs nothing of libc beyond memcpy/memset) */
static int same_payload(const uint8_t *a, const uint8_t *b)
{
    unsigned i;
    for (i = 0u; i < LEN_MOTOR; i++)
        if (a[i] != b[i]) return 0;
    return 1;
}

static int32_t clamp_mv(int32_t v, int32_t lim, uint8_t *clamped)
{
    if (v > lim) {
        *clamped = 1u;
        return lim;
    }
    if (v < -lim) {
        *clamped = 1u;
        return -lim;
    }
    return v;
}

static heli_fw_verdict motor(heli_fw *fw, const uint8_t *data, uint32_t now)
{
    heli_fw_counters *c = &fw->cnt;
    struct heli_rig_motor_command_t m;
    int32_t f, b;
    uint16_t seq, ref, d, ahead;
    uint8_t clamped = 0u;
    (void)heli_rig_motor_command_unpack(&m, data, LEN_MOTOR);
    f = m.v_front;
    b = m.v_back;
    seq = m.seq;
    ref = m.sample_ref;
    d = (uint16_t)(seq - fw->last_seq);
    fw->cmd_mv[0] = f;
    fw->cmd_mv[1] = b;
    set_rx(fw, f, b, seq, ref);
    if (!fw->armed) {
        c->ignored_disarmed++;
        return HELI_V_DISARMED;
    }
    if (fw->have_seq && !(d != 0u && d <= HELI_SEQ_WINDOW)) {
        heli_fw_verdict v;
        c->replayed++;
        if (d == 0u && same_payload(data, fw->last_payload)) {
            c->duplicates++;   /* the same frame twice (CAN double reception): harmless */
            return HELI_V_DUPLICATE;
        }
        if (d == 0u || d >= 0x10000u - HELI_SEQ_WINDOW) {
            c->behind++;
            v = HELI_V_BEHIND;
        } else {
            c->out_of_window++;
            v = HELI_V_OUT_OF_WINDOW;
        }
        foreign(fw, d == 0u, now);
        return fw->second_sender ? HELI_V_SECOND_SENDER : v;
    }
    ahead = (uint16_t)(ref - (uint16_t)fw->k + 1u);
    if (ahead != 0u && ahead < 0x8000u) {
        /* computed from a sample the rig has not published: no sender reading our encoders sent it */
        c->bad_commands++;
        latch(fw, HELI_FAULT_BAD_COMMAND);
        return HELI_V_BAD_COMMAND;
    }
    fw->have_seq = 1u;
    fw->last_seq = seq;
    fw->applied_seq = seq;
    memcpy(fw->last_payload, data, LEN_MOTOR);
    fw->applied_since_foreign = 1u;
    fw->t_feed = now;
    f = clamp_mv(f, fw->cfg.v_limit_mv, &clamped);
    b = clamp_mv(b, fw->cfg.v_limit_mv, &clamped);
    fw->motor_mv[0] = f;
    fw->motor_mv[1] = b;
    set_rx(fw, f, b, seq, ref);
    fw->clamping = clamped;
    c->applied++;
    if (clamped) c->clamped++;
    fw->latency_us = latency(fw, ref, now);
    return HELI_V_APPLIED;
}

static heli_fw_verdict heartbeat(heli_fw *fw, const uint8_t *data, uint32_t now)
{
    struct heli_rig_host_heartbeat_t m;
    uint16_t counter;
    uint8_t state;
    heli_fw_verdict v = HELI_V_HEARTBEAT;
    (void)heli_rig_host_heartbeat_unpack(&m, data, LEN_HOST_HB);
    counter = m.counter;
    state = m.state;
    set_rx(fw, counter, state, 0, 0);
    fw->cnt.heartbeats++;
    /* feeds the watchdog only from a flying host whose counter advances */
    if (fw->armed && state == HELI_HOST_FLYING) {
        int ahead = in_window(counter, fw->last_hb);
        if (fw->have_hb && ahead) {
            fw->t_feed = now;
            fw->cnt.heartbeat_feeds++;
            v = HELI_V_HEARTBEAT_FED;
        }
        if (!fw->have_hb || ahead) {
            fw->have_hb = 1u;
            fw->last_hb = counter;
        }
    }
    return v;
}

static heli_fw_verdict enable(heli_fw *fw, const uint8_t *data, uint32_t now)
{
    heli_fw_counters *c = &fw->cnt;
    struct heli_rig_enable_t m;
    uint8_t command, key;
    (void)heli_rig_enable_unpack(&m, data, LEN_ENABLE);
    command = m.command;
    key = m.key;
    set_rx(fw, command, key, m.seq, 0);
    if (key != HELI_ENABLE_KEY || command > HELI_CMD_RESET) {
        c->rejected++;
        return HELI_V_REJECTED;
    }
    if (command == HELI_CMD_ARM) {
        if (fw->estop_latched || fw->watchdog_tripped || fw->second_sender || fw->latched_fault) {
            c->arm_refused++;
            return HELI_V_ARM_REFUSED;
        }
        new_window(fw);   /* a fresh sequence window whether or not it was armed */
        if (fw->armed) return HELI_V_ALREADY_ARMED;
        fw->armed = 1u;
        fw->t_feed = now;
        c->arms++;
        return HELI_V_ARMED;
    }
    if (command == HELI_CMD_DISARM) {
        if (fw->armed) c->disarms++;
        fw->armed = 0u;
        zero(fw);
        return HELI_V_DISARMED;
    }
    /* reset: clear latched faults, stay disarmed */
    fw->estop_latched = 0u;
    fw->watchdog_tripped = 0u;
    fw->second_sender = 0u;
    fw->latched_fault = HELI_FAULT_NONE;
    fw->oc_on[0] = 0u;
    fw->oc_on[1] = 0u;
    fw->silent_run = 0u;
    new_window(fw);
    fw->armed = 0u;
    zero(fw);
    c->resets++;
    return HELI_V_RESET;
}

heli_fw_verdict heli_fw_on_frame(heli_fw *fw, uint16_t id, const uint8_t *data, uint8_t len,
                                 uint32_t now_us)
{
    heli_fw_verdict v;
    fw->cnt.rx++;
    if (is_rig_to_host(id)) {
        fw->cnt.foreign++;
        return HELI_V_FOREIGN;
    }
    if (host_len(id) == 0u || host_len(id) != len || data == NULL) {
        fw->cnt.rejected++;
        set_rx(fw, len, 0, 0, 0);
        return HELI_V_REJECTED;
    }
    if (id == HELI_ID_MOTOR_COMMAND) {
        v = motor(fw, data, now_us);
    } else if (id == HELI_ID_HOST_HEARTBEAT) {
        v = heartbeat(fw, data, now_us);
    } else if (id == HELI_ID_ENABLE) {
        v = enable(fw, data, now_us);
    } else { /* EStop */
        struct heli_rig_e_stop_t m;
        (void)heli_rig_e_stop_unpack(&m, data, LEN_ESTOP);
        set_rx(fw, m.magic, m.reason, 0, 0);
        if (m.magic != HELI_ESTOP_MAGIC) {
            fw->cnt.rejected++;
            v = HELI_V_REJECTED;
        } else {
            fw->cnt.estops++;
            fw->estop_latched = 1u;
            fw->armed = 0u;
            zero(fw);
            v = HELI_V_ESTOP;
        }
    }
    status_if_changed(fw);
    return v;
}

/* --- samples ---------------------------------------------------------------------------- */

static void overcurrent(heli_fw *fw, uint32_t t, const int32_t ma[2])
{
    unsigned i;
    for (i = 0u; i < 2u; i++) {
        if (ma[i] > fw->cfg.overcurrent_ma) {
            if (!fw->oc_on[i]) {
                fw->oc_on[i] = 1u;
                fw->oc_since[i] = t;
            }
            if (sdiff(t, fw->oc_since[i]) >= (int32_t)fw->cfg.overcurrent_us
                && fw->latched_fault == HELI_FAULT_NONE) {
                fw->cnt.overcurrents++;
                latch(fw, HELI_FAULT_OVERCURRENT);
            }
        } else {
            fw->oc_on[i] = 0u;
        }
    }
}

/* Whether a fresh reading moved further from the last fresh one than the beam can in ``elapsed``
 * samples (1 + the stale ones between them): enc_step a sample, times the samples.  A limit past
 * INT32_MAX allows every move a 32-bit counter difference can show. */
static int jumped(const heli_fw *fw, const int32_t counts[3], uint32_t elapsed)
{
    unsigned i;
    for (i = 0u; i < 3u; i++) {
        int32_t step = fw->cfg.enc_step[i];
        int32_t d = sdiff((uint32_t)counts[i], (uint32_t)fw->prev[i]);   /* wrap-safe: 32-bit counters */
        int32_t lim;
        if (step != 0 && elapsed > (uint32_t)(INT32_MAX / step)) continue;
        lim = step * (int32_t)elapsed;
        if (d > lim || d < -lim) return 1;
    }
    return 0;
}

/* a counter register's low 16 bits, as the Encoders signal carries them (two's complement) */
static int16_t wrap16(int32_t v)
{
    uint16_t u = (uint16_t)((uint32_t)v & 0xFFFFu);
    return (u & 0x8000u) ? (int16_t)(-(int32_t)(uint16_t)(~u) - 1) : (int16_t)u;
}

static void encoders(heli_fw *fw, const int32_t counts[3], uint32_t k)
{
    heli_fw_frame *f = emit(fw, HELI_ID_ENCODERS, HELI_RIG_ENCODERS_LENGTH);
    if (f != NULL) {
        struct heli_rig_encoders_t m;
        m.elevation = wrap16(counts[0]);
        m.pitch = wrap16(counts[1]);
        m.travel = wrap16(counts[2]);
        m.sample = (uint16_t)(k & 0xFFFFu);
        (void)heli_rig_encoders_pack(f->data, &m, sizeof f->data);
    }
}

static void rig_heartbeat(heli_fw *fw, uint32_t t, uint32_t k)
{
    heli_fw_frame *f = emit(fw, HELI_ID_RIG_HEARTBEAT, HELI_RIG_RIG_HEARTBEAT_LENGTH);
    if (f != NULL) {
        struct heli_rig_rig_heartbeat_t m;
        m.timestamp = t;
        m.sample = (uint16_t)(k & 0xFFFFu);
        m.counter = fw->hb_counter;
        (void)heli_rig_rig_heartbeat_pack(f->data, &m, sizeof f->data);
    }
    fw->hb_counter++;
}

void heli_fw_on_sample(heli_fw *fw, uint32_t t_us, const heli_fw_inputs *in)
{
    const heli_fw_config *cfg = &fw->cfg;
    const int32_t *counts = in->counts;
    uint32_t k = fw->k;
    uint8_t lf = 0u;
    uint32_t elapsed = 1u;   /* samples since the last fresh reading, this one included */
    int due;
    if (!fw->started) {
        fw->started = 1u;
        fw->next_status = t_us;
        fw->next_hb = t_us;
    }
    /* watchdog: only while armed; no applied command / advancing flying heartbeat for watchdog_us */
    if (fw->armed && sdiff(t_us, fw->t_feed) >= (int32_t)cfg->watchdog_us) {
        fw->armed = 0u;
        fw->watchdog_tripped = 1u;
        zero(fw);
        fw->cnt.watchdog_trips++;
    }
    if (in->fresh) {
        elapsed = (fw->silent_run < 0xFFFFFFFFu) ? fw->silent_run + 1u : 0xFFFFFFFFu;
        fw->silent_run = 0u;
    } else {
        counts = fw->prev;   /* nothing read: the last reading is published again */
        if (fw->silent_run < 0xFFFFFFFFu) fw->silent_run++;
        if (cfg->silent_samples != 0u && fw->silent_run >= cfg->silent_samples
            && fw->latched_fault == HELI_FAULT_NONE) {
            fw->cnt.encoder_silences++;
            latch(fw, HELI_FAULT_ENCODER_SILENT);
        }
    }
    if (counts[0] <= cfg->limit_lo[0] || counts[0] >= cfg->limit_hi[0]) lf = HELI_FLAG_ELEVATION_LIMIT;
    if (counts[1] <= cfg->limit_lo[1] || counts[1] >= cfg->limit_hi[1]) lf |= HELI_FLAG_PITCH_LIMIT;
    fw->limit_flags = lf;
    overcurrent(fw, t_us, in->current_ma);   /* the current over the period that just ended */
    if (in->fresh) {
        if (fw->have_prev && fw->latched_fault == HELI_FAULT_NONE && jumped(fw, counts, elapsed)) {
            fw->cnt.encoder_faults++;
            latch(fw, HELI_FAULT_ENCODER);
        }
        fw->have_prev = 1u;
        memcpy(fw->prev, in->counts, sizeof fw->prev);
    }
    encoders(fw, counts, k);
    fw->ring[k % HELI_RING] = in->publish_us;
    due = sdiff(t_us, fw->next_status) >= 0;
    if (state_word(fw) != fw->sent_state || due) {
        status(fw);
        if (due) {
            fw->next_status += cfg->status_period_us;
            if (sdiff(fw->next_status, t_us) <= 0) fw->next_status = t_us + cfg->status_period_us;
        }
    }
    if (sdiff(t_us, fw->next_hb) >= 0) {
        rig_heartbeat(fw, t_us, k);
        fw->next_hb += cfg->heartbeat_period_us;
        if (sdiff(fw->next_hb, t_us) <= 0) fw->next_hb = t_us + cfg->heartbeat_period_us;
    }
    fw->cnt.samples++;
    fw->k = k + 1u;
}

unsigned heli_fw_sample_take(heli_fw *fw, uint32_t t_us, int32_t elevation, int32_t pitch, int32_t travel,
                             uint8_t fresh, int32_t current_front_ma, int32_t current_back_ma,
                             uint32_t publish_us, heli_fw_frame *out, unsigned cap)
{
    heli_fw_inputs in;
    in.counts[0] = elevation;
    in.counts[1] = pitch;
    in.counts[2] = travel;
    in.fresh = fresh;
    in.current_ma[0] = current_front_ma;
    in.current_ma[1] = current_back_ma;
    in.publish_us = publish_us;
    heli_fw_on_sample(fw, t_us, &in);
    return heli_fw_take(fw, out, cap);
}
