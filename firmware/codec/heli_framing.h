/*
 * heli_framing.h -- the rig protocol over a byte stream (UART), as drivers/serial_framing.py.
 *
 * A frame on the wire is COBS(id_lo id_hi len payload crc_lo crc_hi) 0x00: the frame ID and
 * payload of the CAN protocol, a CRC-16/XMODEM (poly 0x1021, init 0) over id, len and payload,
 * COBS so that 0x00 only ever delimits frames, and the delimiter.  Byte-equal to the Python
 * encoder; the decoder counts what it drops exactly as FrameDecoder.stats does.  No heap, no
 * globals: the decoder is a fixed buffer of one partial frame (HELI_FRAME_MAX_ENCODED bytes).
 */
#ifndef HELI_FRAMING_H
#define HELI_FRAMING_H

#include <stddef.h>
#include <stdint.h>

#define HELI_FRAME_MAX_PAYLOAD 8u
#define HELI_FRAME_MAX_DECODED (3u + HELI_FRAME_MAX_PAYLOAD + 2u)  /* header, payload, crc */
#define HELI_FRAME_MAX_ENCODED (HELI_FRAME_MAX_DECODED + 1u)       /* COBS adds one byte per 254 */
#define HELI_FRAME_MAX_WIRE (HELI_FRAME_MAX_ENCODED + 1u)          /* with the delimiter */

typedef struct {
    uint32_t frames;           /* frames decoded and passed on */
    uint32_t rejected_frames;  /* delimited chunks that were not a valid known frame */
    uint32_t rejected_bytes;   /* bytes of those chunks (and of an oversize run) */
    uint32_t truncated;        /* of rejected: too short for header + crc, or a wrong length byte */
    uint32_t corrupted;        /* of rejected: bad COBS or bad CRC */
    uint32_t oversize;         /* of rejected: longer than any valid frame */
    uint32_t unknown;          /* of rejected: well-formed but not a protocol frame / wrong length */
} heli_framing_stats;

typedef struct {
    uint8_t buf[HELI_FRAME_MAX_ENCODED];
    uint8_t len;
    uint8_t overflow;          /* inside an oversize run: discard until the next delimiter */
    heli_framing_stats stats;
} heli_frame_decoder;

/* CRC-16/XMODEM of n bytes, from crc (0 to start): binascii.crc_hqx. */
uint16_t heli_crc16(const uint8_t *data, size_t n, uint16_t crc);

/* 1 when (id, len) is a frame of the protocol with its exact length (protocol.is_known). */
int heli_frame_known(uint16_t id, uint8_t len);

/* One wire frame, delimiter included, into out (room for HELI_FRAME_MAX_WIRE bytes); its length,
   or 0 when len > HELI_FRAME_MAX_PAYLOAD. */
size_t heli_frame_encode(uint16_t id, const uint8_t *payload, uint8_t len, uint8_t *out);

void heli_frame_decoder_init(heli_frame_decoder *d);

/* Feed one received byte.  Returns 1 when it completed a valid known frame (into *id, payload
   (room for 8) and *len), 0 otherwise; never fails on input. */
int heli_frame_decoder_feed(heli_frame_decoder *d, uint8_t byte, uint16_t *id, uint8_t *payload,
                            uint8_t *len);

#endif /* HELI_FRAMING_H */
