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
static int er_counts(double angle, int32_t cpr, int32_t *out)
{
    const double f = floor(angle * (double)cpr / (2.0 * 3.141592653589793));
    double r;
    uint32_t u;
    if (!isfinite(f)) {
        return 0;                             /* Python's int(floor(inf)) raises */
    }
    r = fmod(f, 4294967296.0);                /* exact: f is an integer */
    u = (uint32_t)(int64_t)r;                 /* modulo 2^32, as Python's & 0xFFFFFFFF */
    *out = (u <= 0x7FFFFFFFu) ? (int32_t)u : (int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1;
    return 1;
}

/* heli_fw_take into the caller's byte buffer (through a frame of its own type, then copied: the buffer is
 * bytes for the binding to read) */
static unsigned er_take(heli_fw *fw, uint8_t *dst, unsigned room)
{
    heli_fw_frame got[HELI_OUT_QUEUE];
    const unsigned n = heli_fw_take(fw, got, room < HELI_OUT_QUEUE ? room : HELI_OUT_QUEUE);
    memcpy(dst, got, (size_t)n * sizeof(heli_fw_frame));
    return n;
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

/* printf's "%.<digits>f" of x (digits 0..7), correctly rounded (half to even on the exact binary value, as
 * glibc's printf and Python's % both do), without printf's general machinery: x * 10^digits as an exact
 * double-double (its product and the product's error, by fma), rounded to the integer it is nearest to.
 * Exact for |x| * 10^digits < 2^51; anything else (and a non-finite x) goes to snprintf.  The length written
 * (at most 40 bytes here), or snprintf's. */
static int er_fixed(char *out, size_t room, double x, int digits)
{
    static const double pow10[8] = {1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6, 1e7};
    static const uint64_t ipow10[8] = {1u, 10u, 100u, 1000u, 10000u, 100000u, 1000000u, 10000000u};
    const int neg = signbit(x) ? 1 : 0;
    const double a = fabs(x);
    double y, r, e, d;
    uint64_t q, ip, fp;
    char buf[40];
    int n = 0;
    if (isnan(x) && room >= 4) {
        memcpy(out, "nan", 4);        /* Python's, whatever its sign bit (printf says -nan) */
        return 3;
    }
    if (digits < 0 || digits > 7 || !(a * pow10[digits] < 2251799813685248.0) || room < 40) {
        return snprintf(out, room, "%.*f", digits, x);
    }
    y = a * pow10[digits];
    e = fma(a, pow10[digits], -y);   /* a * 10^digits == y + e, exactly */
    r = nearbyint(y);                /* half to even */
    d = y - r;                       /* exact: |y| < 2^51 */
    /* |d| < 0.5: r is the nearest (|e| <= ulp(y) / 2 cannot cross a half).  y on a half (d = +-0.5): r is
     * its even neighbour; the exact value is past the half when e points away from r, else r stands
     * (e = 0: a true tie, half to even) */
    if (d == 0.5 && e > 0.0) {
        r += 1.0;
    } else if (d == -0.5 && e < 0.0) {
        r -= 1.0;
    }
    q = (uint64_t)r;
    ip = q / ipow10[digits];
    fp = q % ipow10[digits];
    if (neg) {
        buf[n++] = '-';
    }
    {
        char tmp[24];
        int k = 0;
        do {
            tmp[k++] = (char)('0' + (int)(ip % 10u));
            ip /= 10u;
        } while (ip != 0u);
        while (k > 0) {
            buf[n++] = tmp[--k];
        }
    }
    if (digits > 0) {
        int i;
        buf[n++] = '.';
        for (i = digits - 1; i >= 0; i--) {
            buf[n + i] = (char)('0' + (int)(fp % 10u));
            fp /= 10u;
        }
        n += digits;
    }
    memcpy(out, buf, (size_t)n);
    out[n] = '\0';
    return n;
}

int er_format_fixed(char *out, size_t room, double x, int digits)
{
    return er_fixed(out, room, x, digits);
}

/* Appends to *p: ``x`` as "%.<digits>f" then ``sep``; false when the room is short. */
static int er_put_fixed(char **p, const char *end, double x, int digits, char sep)
{
    const int w = er_fixed(*p, (size_t)(end - *p), x, digits);
    if (w < 0 || w + 1 >= end - *p) {
        return 0;
    }
    *p += w;
    *(*p)++ = sep;
    return 1;
}

/* Appends to *p: ``v`` in decimal then ``sep``; false when the room is short. */
static int er_put_int(char **p, const char *end, long long v, char sep)
{
    char tmp[24];
    int k = 0;
    unsigned long long u = (v < 0) ? 0ull - (unsigned long long)v : (unsigned long long)v;
    if (end - *p < 26) {
        return 0;
    }
    do {
        tmp[k++] = (char)('0' + (int)(u % 10u));
        u /= 10u;
    } while (u != 0u);
    if (v < 0) {
        *(*p)++ = '-';
    }
    while (k > 0) {
        *(*p)++ = tmp[--k];
    }
    *(*p)++ = sep;
    return 1;
}

/* RigLog.sample's row: "%.6f,%d,%.3f,%.3f,%.3f,%.3f,%d,%d,%d,%.7f,%.7f,%.7f\n"; its length, or -1. */
static int er_sample_row(char *out, size_t room, double t, int64_t k, double cf, double cb, double vf, double vb,
                         int armed, int flags, int fault, double eps, double rho, double lam)
{
    char *p = out;
    const char *const end = out + room;
    if (er_put_fixed(&p, end, t, 6, ',') && er_put_int(&p, end, (long long)k, ',')
        && er_put_fixed(&p, end, cf, 3, ',') && er_put_fixed(&p, end, cb, 3, ',')
        && er_put_fixed(&p, end, vf, 3, ',') && er_put_fixed(&p, end, vb, 3, ',')
        && er_put_int(&p, end, armed, ',') && er_put_int(&p, end, flags, ',') && er_put_int(&p, end, fault, ',')
        && er_put_fixed(&p, end, eps, 7, ',') && er_put_fixed(&p, end, rho, 7, ',')
        && er_put_fixed(&p, end, lam, 7, '\n') && p < end) {
        *p = '\0';
        return (int)(p - out);
    }
    return -1;
}

/* Appends to *p: the name (at most ER_NAME_LEN bytes, NUL-ended before) then ``sep``; false when short. */
static int er_put_name(char **p, const char *end, const char *name, char sep)
{
    size_t n = 0;
    while (n < ER_NAME_LEN && name[n] != '\0') {
        n++;
    }
    if ((size_t)(end - *p) < n + 2u) {
        return 0;
    }
    memcpy(*p, name, n);
    *p += n;
    *(*p)++ = sep;
    return 1;
}

/* RigLog.received's row: "%.6f,%d,<frame>,<verdict>,a,b,c,d,%d\n" (a, b "%.3f" volts when ``volts``); its
 * length, or -1. */
static int er_rx_row(char *out, size_t room, double t, uint16_t id, const char *frame, const char *verdict,
                     int volts, const er_rig *rig, const heli_fw_rx_info *r, int64_t k)
{
    char *p = out;
    const char *const end = out + room;
    int ok = er_put_fixed(&p, end, t, 6, ',') && er_put_int(&p, end, id, ',') && er_put_name(&p, end, frame, ',')
             && er_put_name(&p, end, verdict, ',');
    if (ok && volts) {
        ok = er_put_fixed(&p, end, er_volts(rig, r->a), 3, ',') && er_put_fixed(&p, end, er_volts(rig, r->b), 3, ',');
    } else if (ok) {
        ok = er_put_int(&p, end, r->a, ',') && er_put_int(&p, end, r->b, ',');
    }
    if (ok && er_put_int(&p, end, r->c, ',') && er_put_int(&p, end, r->d, ',') && er_put_int(&p, end, (long long)k, '\n')
        && p < end) {
        *p = '\0';
        return (int)(p - out);
    }
    return -1;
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
        int32_t c0, c1, c2;
        if (rig->n_frames + HELI_OUT_QUEUE > ER_MAX_FRAMES
            || (rig->log_on && ER_LOG_BYTES - rig->log_len < ER_LOG_LINE_MAX)) {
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
        if (!er_counts((double)rig->elevation_sign * (eps - rig->eps0 + rig->offset_e), rig->cpr[0], &c0)
            || !er_counts(rho + rig->offset_p, rig->cpr[1], &c1) || !er_counts(lam, rig->cpr[2], &c2)) {
            return ER_COUNTS;
        }
        (void)heli_fw_sample_take(fw, (uint32_t)llrint((double)k * rig->us_per_sample), c0, c1, c2,
                                  1u, 0, 0, (uint32_t)now_us, NULL, 0u);
        n = er_take(fw, rig->frames + rig->n_frames * ER_FRAME_BYTES, ER_MAX_FRAMES - rig->n_frames);
        rig->n_frames += n;
        rig->v_front = er_volts(rig, fw->motor_mv[0]);
        rig->v_back = er_volts(rig, fw->motor_mv[1]);
        if (rig->log_on) {
            const size_t room = (size_t)(ER_LOG_BYTES - rig->log_len);
            const int w = er_sample_row(rig->log + rig->log_len, room, t, k, (double)fw->cmd_mv[0] * rig->volt_lsb,
                                        (double)fw->cmd_mv[1] * rig->volt_lsb, rig->v_front, rig->v_back,
                                        fw->armed ? 1 : 0, (int)heli_fw_flags(fw), (int)heli_fw_fault(fw),
                                        eps, rho, lam);
            if (w > 0 && (size_t)w < room) {
                rig->log_len += (uint32_t)w;
                rig->log_rows += 1u;
            }
        }
        rig->k = k + 1;
        if (rig->log_on && rig->log_rows >= rig->log_flush_rows) {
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

int er_frame(er_rig *rig, void *fw_v, uint16_t id, const uint8_t *data, uint8_t len, int64_t now_us, double t_s)
{
    heli_fw *fw = (heli_fw *)fw_v;
    const int v = (int)heli_fw_on_frame(fw, id, data, len, (uint32_t)now_us);
    unsigned n;
    n = er_take(fw, rig->frames + rig->n_frames * ER_FRAME_BYTES, ER_MAX_FRAMES - rig->n_frames);
    rig->n_frames += n;
    rig->v_front = er_volts(rig, fw->motor_mv[0]);
    rig->v_back = er_volts(rig, fw->motor_mv[1]);
    if (rig->rx_log_on && v != rig->verdict_foreign && v >= 0 && (uint32_t)v < rig->n_verdicts
        && v < ER_NAMES && ER_RX_BYTES - rig->rx_len >= ER_RX_LINE_MAX) {
        const size_t room = (size_t)(ER_RX_BYTES - rig->rx_len);
        const heli_fw_rx_info *r = &fw->rx_info;
        char *out = rig->rx_log + rig->rx_len;
        int w;
        w = er_rx_row(out, room, t_s, id, er_frame_name(rig, id), rig->verdict_name[v],
                      id == rig->motor_command_id && v != rig->verdict_rejected, rig, r, rig->k);
        if (w > 0 && (size_t)w < room) {
            rig->rx_len += (uint32_t)w;
        }
    }
    return v | ((ER_RX_BYTES - rig->rx_len < ER_RX_LINE_MAX) ? ER_RX_FULL : 0) | (rig->n_frames ? ER_FRAMES : 0);
}
