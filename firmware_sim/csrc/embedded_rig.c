/* The embedded rig's sample path in C (embedded_rig.h says why).  Each step below is the line of
 * firmware_sim/firmware.py RigFirmware._sample / _collect / RigLog.sample it stands for, with the same
 * arithmetic, so that the two paths give the same doubles, counts and text. */
#include "embedded_rig.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "heli_fw.h"
#include "heli_plant.h"

typedef char er_frame_size_is_12[(sizeof(heli_fw_frame) == ER_FRAME_BYTES) ? 1 : -1];
typedef char er_frames_fit[(ER_FRAMES_BYTES == ER_MAX_FRAMES * ER_FRAME_BYTES) ? 1 : -1];

/* Python's math.floor(angle * cpr / (2 pi)) wrapped to int32 as the core's counters hold it
 * (drivers.protocol.rad_to_counts, then c_core's wrap): exact for every finite angle. */
static int32_t er_counts(double angle, int32_t cpr)
{
    const double f = floor(angle * (double)cpr / (2.0 * 3.141592653589793));
    const double r = fmod(f, 4294967296.0);   /* exact: f is an integer */
    const uint32_t u = (uint32_t)(int64_t)r;  /* modulo 2^32, as Python's & 0xFFFFFFFF */
    return (u <= 0x7FFFFFFFu) ? (int32_t)u : (int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1;
}

/* RigFirmware._volts: the clamp's value exactly as configured, every other as mV times the LSB. */
static double er_volts(const er_rig *rig, int32_t mv)
{
    if (mv == rig->v_limit_mv) {
        return rig->v_limit;
    }
    if (mv == -rig->v_limit_mv) {
        return -rig->v_limit;
    }
    return (double)mv * rig->volt_lsb;
}

/* Injection.disturbance(t): the sum, in table order, of what is on at t. */
static void er_disturbance_at(const er_rig *rig, double t, double *d_eps, double *d_rho)
{
    double d[2] = {0.0, 0.0};
    uint32_t i;
    for (i = 0; i < rig->n_disturbances && i < ER_MAX_DISTURBANCES; i++) {
        const er_disturbance *e = &rig->dist[i];
        if (e->start <= t && t < e->stop && (e->axis == 0 || e->axis == 1)) {
            if (e->kind == 2) {
                d[e->axis] += e->amp * sin(e->omega * (t - e->start) + e->phase);
            } else {
                d[e->axis] += e->amp;
            }
        }
    }
    *d_eps = d[0];
    *d_rho = d[1];
}

int er_run(er_rig *rig, void *fw_v, void *plant_v, int64_t now_us, int32_t inj_active, double inj_t0)
{
    heli_fw *fw = (heli_fw *)fw_v;
    hp_plant *pl = (hp_plant *)plant_v;
    const double T = rig->sample_period;
    while (llrint((double)rig->k * rig->us_per_sample) <= now_us) {
        const int64_t k = rig->k;
        const double t = (double)k * T;
        const double ti = inj_active ? t - inj_t0 : t;
        double eps, rho, lam;
        unsigned n;
        if (rig->n_frames + HELI_OUT_QUEUE > ER_MAX_FRAMES
            || (rig->log_flush_rows > 0 && ER_LOG_BYTES - rig->log_len < ER_LOG_LINE_MAX)) {
            return ER_MORE;   /* no room for a sample's frames or its log row */
        }
        if (k > 0) {
            double d_eps = 0.0, d_rho = 0.0;
            int code;
            if (inj_active) {
                er_disturbance_at(rig, ti - T, &d_eps, &d_rho);
            }
            code = hp_step(pl, rig->v_front, rig->v_back, T, d_eps, d_rho);
            if (code != HP_OK) {
                rig->fail_code = code;
                rig->fail_v_front = rig->v_front;
                rig->fail_v_back = rig->v_back;
                rig->fail_dt = T;
                rig->fail_d_eps = d_eps;
                rig->fail_d_rho = d_rho;
                return ER_PLANT;
            }
        }
        eps = pl->x[0];
        rho = pl->x[1];
        lam = pl->x[2];
        (void)heli_fw_sample_take(fw, (uint32_t)llrint((double)k * rig->us_per_sample),
                                  er_counts((double)rig->elevation_sign * (eps - rig->eps0 + rig->offset_e),
                                            rig->cpr[0]),
                                  er_counts(rho + rig->offset_p, rig->cpr[1]), er_counts(lam, rig->cpr[2]),
                                  1u, 0, 0, (uint32_t)now_us, NULL, 0u);
        n = heli_fw_take(fw, (heli_fw_frame *)(void *)(rig->frames + rig->n_frames * ER_FRAME_BYTES),
                         ER_MAX_FRAMES - rig->n_frames);
        rig->n_frames += n;
        rig->v_front = er_volts(rig, fw->motor_mv[0]);
        rig->v_back = er_volts(rig, fw->motor_mv[1]);
        if (rig->log_flush_rows > 0) {
            const size_t room = (size_t)(ER_LOG_BYTES - rig->log_len);
            const int w = snprintf(rig->log + rig->log_len, room,
                                   "%.6f,%lld,%.3f,%.3f,%.3f,%.3f,%d,%d,%d,%.7f,%.7f,%.7f\n", t, (long long)k,
                                   (double)fw->cmd_mv[0] * rig->volt_lsb, (double)fw->cmd_mv[1] * rig->volt_lsb,
                                   rig->v_front, rig->v_back, fw->armed ? 1 : 0, (int)heli_fw_flags(fw),
                                   (int)heli_fw_fault(fw), eps, rho, lam);
            if (w > 0 && (size_t)w < room) {
                rig->log_len += (uint32_t)w;
                rig->log_rows += 1u;
            }
        }
        rig->k = k + 1;
        if (rig->log_flush_rows > 0 && rig->log_rows >= rig->log_flush_rows) {
            return ER_MORE;   /* a flush due after this sample, as RigLog.sample does it */
        }
    }
    return ER_DONE;
}

static const char *er_frame_name(const er_rig *rig, uint16_t id)
{
    uint32_t i;
    for (i = 0; i < rig->n_frame_names && i < ER_NAMES; i++) {
        if (rig->frame_name_id[i] == id) {
            return rig->frame_name[i];
        }
    }
    return rig->unknown_name;
}

int er_frame(er_rig *rig, void *fw_v, uint16_t id, const uint8_t *data, uint8_t len, int64_t now_us, double t_s,
             int64_t k)
{
    heli_fw *fw = (heli_fw *)fw_v;
    const int v = (int)heli_fw_on_frame(fw, id, data, len, (uint32_t)now_us);
    unsigned n;
    n = heli_fw_take(fw, (heli_fw_frame *)(void *)(rig->frames + rig->n_frames * ER_FRAME_BYTES),
                     ER_MAX_FRAMES - rig->n_frames);
    rig->n_frames += n;
    rig->v_front = er_volts(rig, fw->motor_mv[0]);
    rig->v_back = er_volts(rig, fw->motor_mv[1]);
    if (rig->rx_log_on && v != rig->verdict_foreign && v >= 0 && (uint32_t)v < rig->n_verdicts
        && v < ER_NAMES && ER_RX_BYTES - rig->rx_len >= ER_RX_LINE_MAX) {
        const size_t room = (size_t)(ER_RX_BYTES - rig->rx_len);
        const heli_fw_rx_info *r = &fw->rx_info;
        char *out = rig->rx_log + rig->rx_len;
        int w;
        if (id == rig->motor_command_id && v != rig->verdict_rejected) {
            w = snprintf(out, room, "%.6f,%d,%.*s,%.*s,%.3f,%.3f,%ld,%ld,%lld\n", t_s, (int)id,
                         ER_NAME_LEN, er_frame_name(rig, id), ER_NAME_LEN, rig->verdict_name[v],
                         er_volts(rig, r->a), er_volts(rig, r->b), (long)r->c, (long)r->d, (long long)k);
        } else {
            w = snprintf(out, room, "%.6f,%d,%.*s,%.*s,%ld,%ld,%ld,%ld,%lld\n", t_s, (int)id,
                         ER_NAME_LEN, er_frame_name(rig, id), ER_NAME_LEN, rig->verdict_name[v],
                         (long)r->a, (long)r->b, (long)r->c, (long)r->d, (long long)k);
        }
        if (w > 0 && (size_t)w < room) {
            rig->rx_len += (uint32_t)w;
        }
    }
    return (ER_RX_BYTES - rig->rx_len < ER_RX_LINE_MAX) ? (v | ER_RX_FULL) : v;
}
