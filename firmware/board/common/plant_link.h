/*
 * plant_link.h -- the processor-in-the-loop plant link on UART1 (docs/firmware.md, "The plant link").
 *
 * What a lab's board gets from its timers and PWM, this board gets from a plant process
 * (`heli-rig plant --bus serial:<UART1's pty>`), over the host link's own serial framing
 * (COBS + CRC-16, firmware/codec) with two ids of its own:
 *
 *   PlantSample   0x400, MCU -> plant, once a sample, 8 bytes little-endian:
 *       sample u16    the sample's tick number, modulo 2^16 (the plant steps one period per tick)
 *       v_front i16   mV the front motor got over the period that just ended (the PWM register)
 *       v_back i16    mV the back motor got
 *       seq u8        low byte of the last applied MotorCommand.seq (the observer's accounting)
 *       state u8      bit 0 armed, bits 1-4 RigStatus fault (15: the board's own safe stop),
 *                     bit 6 the previous sample's reading was not fresh, bit 7 this sample runs late
 *   PlantEncoders 0x410, plant -> MCU, the answer, 8 bytes: elevation i16, pitch i16, travel i16
 *       (the three quadrature counters, as Encoders carries them), sample u16 (the one answered)
 *
 * An answer that has not come by the next tick leaves the sample's reading not fresh (the core
 * republishes the last counts and, after silent_samples of them, latches encoder_silent).
 */
#ifndef PLANT_LINK_H
#define PLANT_LINK_H

#include <stdint.h>

#define PLANT_ID_SAMPLE   0x400u
#define PLANT_ID_ENCODERS 0x410u
#define PLANT_LEN         8u
#define PLANT_WIRE_MAX    (3u + PLANT_LEN + 2u + 1u)   /* COBS-encoded frame without its delimiter */

#define PLANT_STATE_ARMED        0x01u
#define PLANT_STATE_FAULT_SHIFT  1u
#define PLANT_STATE_FAULT_MASK   0x1Eu
#define PLANT_FAULT_BOARD        15u     /* board_halt(): the firmware stopped itself */
#define PLANT_STATE_PREV_STALE   0x40u
#define PLANT_STATE_LATE         0x80u

/* The plant link's receiver: the framing of firmware/codec (COBS, CRC-16 by heli_crc16), taking only
   PlantEncoders (the host link's decoder takes only the rig protocol's ids, so a plant frame on the
   host line, or a host frame here, is rejected either way).  One partial frame held, no more. */
typedef struct {
    uint8_t buf[PLANT_WIRE_MAX];
    uint8_t len;
    uint8_t overflow;            /* inside an oversize run: discard until the next delimiter */
    uint32_t rejected;           /* delimited chunks that were not a PlantEncoders frame */
} plant_decoder;

void plant_decoder_init(plant_decoder *d);
/* One received byte: 1 when it completed a PlantEncoders frame (its counts and sample), else 0. */
int plant_decoder_feed(plant_decoder *d, uint8_t byte, int16_t counts[3], uint16_t *sample);

/* PlantSample's payload into out[PLANT_LEN]. */
void plant_sample_pack(uint8_t out[PLANT_LEN], uint16_t sample, int32_t front_mv, int32_t back_mv,
                       uint8_t seq, uint8_t state);

/* PlantEncoders' payload: 1 and the counts and sample number, 0 when len is not PLANT_LEN. */
int plant_encoders_unpack(const uint8_t *data, uint8_t len, int16_t counts[3], uint16_t *sample);

#endif /* PLANT_LINK_H */
