/*
 * heli_framing.c -- COBS + CRC-16 framing, byte-equal to drivers/serial_framing.py (see the .h).
 */
#include "heli_framing.h"

#include <string.h>

uint16_t heli_crc16(const uint8_t *data, size_t n, uint16_t crc)
{
    size_t i;
    unsigned b;
    for (i = 0u; i < n; i++) {
        crc = (uint16_t)(crc ^ ((uint16_t)data[i] << 8));
        for (b = 0u; b < 8u; b++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

int heli_frame_known(uint16_t id, uint8_t len)
{
    switch (id) {
    case 0x001u: return len == 2u;                       /* EStop */
    case 0x020u: return len == 4u;                       /* Enable */
    case 0x110u: return len == 4u;                       /* HostHeartbeat */
    case 0x100u: case 0x200u: case 0x300u: case 0x310u:  /* MotorCommand, Encoders, RigStatus, RigHeartbeat */
        return len == 8u;
    default: return 0;
    }
}

/* COBS of n (< 254) bytes into out; the encoded length */
static size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0u, o = 1u, i;
    uint8_t code = 1u;
    for (i = 0u; i < n; i++) {
        if (in[i] == 0u) {
            out[code_at] = code;
            code_at = o++;
            code = 1u;
        } else {
            out[o++] = in[i];
            code++;
        }
    }
    out[code_at] = code;
    return o;
}

/* COBS decode of n bytes into out (room for n); the decoded length, or -1 when malformed */
static int cobs_decode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t i = 0u, o = 0u;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0u || i + code - 1u > n) return -1;
        memcpy(&out[o], &in[i], (size_t)code - 1u);
        o += (size_t)code - 1u;
        i += (size_t)code - 1u;
        if (code < 0xFFu && i < n) out[o++] = 0u;
    }
    return (int)o;
}

size_t heli_frame_encode(uint16_t id, const uint8_t *payload, uint8_t len, uint8_t *out)
{
    uint8_t body[HELI_FRAME_MAX_DECODED];
    uint16_t crc;
    size_t n;
    if (len > HELI_FRAME_MAX_PAYLOAD) return 0u;
    body[0] = (uint8_t)(id & 0xFFu);
    body[1] = (uint8_t)(id >> 8);
    body[2] = len;
    if (len > 0u) memcpy(&body[3], payload, len);
    crc = heli_crc16(body, 3u + (size_t)len, 0u);
    body[3u + len] = (uint8_t)(crc & 0xFFu);
    body[4u + len] = (uint8_t)(crc >> 8);
    n = cobs_encode(body, 5u + (size_t)len, out);
    out[n] = 0u;
    return n + 1u;
}

void heli_frame_decoder_init(heli_frame_decoder *d)
{
    memset(d, 0, sizeof *d);
}

static void reject(heli_frame_decoder *d, uint32_t *kind)
{
    d->stats.rejected_frames++;
    d->stats.rejected_bytes += d->len;
    (*kind)++;
}

/* a whole delimited chunk in d->buf: a valid frame out, or counted as rejected */
static int frame(heli_frame_decoder *d, uint16_t *id, uint8_t *payload, uint8_t *len)
{
    uint8_t body[HELI_FRAME_MAX_ENCODED];
    int m = cobs_decode(d->buf, d->len, body);
    size_t pn;
    uint16_t fid;
    if (m < 0) {
        reject(d, &d->stats.corrupted);
        return 0;
    }
    if (m < 5) {
        reject(d, &d->stats.truncated);
        return 0;
    }
    pn = (size_t)m - 2u;
    if ((uint16_t)(body[pn] | ((uint16_t)body[pn + 1u] << 8)) != heli_crc16(body, pn, 0u)) {
        reject(d, &d->stats.corrupted);
        return 0;
    }
    fid = (uint16_t)(body[0] | ((uint16_t)body[1] << 8));
    if ((size_t)body[2] != pn - 3u) {
        reject(d, &d->stats.truncated);
        return 0;
    }
    if (!heli_frame_known(fid, body[2])) {
        reject(d, &d->stats.unknown);
        return 0;
    }
    d->stats.frames++;
    *id = fid;
    *len = body[2];
    memcpy(payload, &body[3], body[2]);
    return 1;
}

int heli_frame_decoder_feed(heli_frame_decoder *d, uint8_t byte, uint16_t *id, uint8_t *payload,
                            uint8_t *len)
{
    int ok = 0;
    if (byte != 0u) {
        if (d->overflow) {
            d->stats.rejected_bytes++;
        } else if (d->len >= HELI_FRAME_MAX_ENCODED) {
            d->stats.rejected_bytes += (uint32_t)d->len + 1u;   /* the run so far and this byte */
            d->len = 0u;
            d->overflow = 1u;
        } else {
            d->buf[d->len++] = byte;
        }
        return 0;
    }
    if (d->overflow) {
        d->overflow = 0u;
        d->stats.rejected_frames++;
        d->stats.oversize++;
    } else if (d->len > 0u) {   /* else back-to-back delimiters: an idle line, not a frame */
        ok = frame(d, id, payload, len);
    }
    d->len = 0u;
    return ok;
}
