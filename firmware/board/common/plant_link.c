/*
 * plant_link.c -- the plant link's two payloads (plant_link.h); little-endian byte by byte, so the
 * layout does not depend on the compiler's struct packing.
 */
#include "plant_link.h"

#include "heli_framing.h"

static int16_t sat16(int32_t v)
{
    return (int16_t)(v > 32767 ? 32767 : (v < -32768 ? -32768 : v));
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

void plant_sample_pack(uint8_t out[PLANT_LEN], uint16_t sample, int32_t front_mv, int32_t back_mv,
                       uint8_t seq, uint8_t state)
{
    put16(out, sample);
    put16(out + 2, (uint16_t)sat16(front_mv));
    put16(out + 4, (uint16_t)sat16(back_mv));
    out[6] = seq;
    out[7] = state;
}

int plant_encoders_unpack(const uint8_t *data, uint8_t len, int16_t counts[3], uint16_t *sample)
{
    unsigned i;
    if (len != PLANT_LEN)
        return 0;
    for (i = 0; i < 3u; i++)
        counts[i] = (int16_t)get16(data + 2u * i);
    *sample = get16(data + 6);
    return 1;
}

void plant_decoder_init(plant_decoder *d)
{
    d->len = 0;
    d->overflow = 0;
    d->rejected = 0;
}

/* COBS-decode a chunk (no delimiter) into out; its decoded length, or -1 when it is not COBS. */
static int cobs_decode(const uint8_t *in, unsigned n, uint8_t *out)
{
    unsigned i = 0, o = 0;
    while (i < n) {
        const uint8_t code = in[i++];
        unsigned j;
        if (code == 0u || i + code - 1u > n)
            return -1;
        for (j = 1u; j < code; j++)
            out[o++] = in[i++];
        if (code != 0xFFu && i < n)
            out[o++] = 0u;
    }
    return (int)o;
}

static int plant_chunk(plant_decoder *d, int16_t counts[3], uint16_t *sample)
{
    uint8_t body[PLANT_WIRE_MAX];
    const int n = cobs_decode(d->buf, d->len, body);
    d->len = 0;
    /* id_lo id_hi len payload crc_lo crc_hi */
    if (n != (int)(3u + PLANT_LEN + 2u) || get16(body) != PLANT_ID_ENCODERS || body[2] != PLANT_LEN ||
        get16(body + 3u + PLANT_LEN) != heli_crc16(body, 3u + PLANT_LEN, 0u)) {
        d->rejected++;
        return 0;
    }
    return plant_encoders_unpack(body + 3, PLANT_LEN, counts, sample);
}

int plant_decoder_feed(plant_decoder *d, uint8_t byte, int16_t counts[3], uint16_t *sample)
{
    if (byte != 0u) {
        if (d->overflow)
            return 0;
        if (d->len >= sizeof d->buf) {
            d->overflow = 1;
            d->len = 0;
            return 0;
        }
        d->buf[d->len++] = byte;
        return 0;
    }
    if (d->overflow) {             /* the end of an oversize run */
        d->overflow = 0;
        d->rejected++;
        return 0;
    }
    if (d->len == 0u)              /* back-to-back delimiters: an idle line */
        return 0;
    return plant_chunk(d, counts, sample);
}
