/*
 * hal.h -- what a board implements for the rig firmware.
 *
 * The core (heli_fw.h) never calls these: it is purely reactive.  The board's
 * glue calls the HAL and hands the results to the core, in two places:
 *
 *   sample interrupt (SysTick at the rig's sample rate):
 *       heli_fw_inputs in;
 *       uint32_t now = hal_time_us();
 *       in.fresh = (uint8_t)hal_read_encoders(in.counts);
 *       hal_read_current_ma(in.current_ma);
 *       in.publish_us = now;
 *       heli_fw_on_sample(&fw, now, &in);
 *       hal_set_motors_mv(heli_fw_motor_mv(&fw, 0), heli_fw_motor_mv(&fw, 1));
 *       while (heli_fw_pop_frame(&fw, &f)) hal_send_frame(&f);
 *
 *   receive (a frame decoded from UART0 with firmware/codec/heli_framing.h, or a CAN mailbox):
 *       heli_fw_on_frame(&fw, id, data, len, hal_time_us());
 *       hal_set_motors_mv(...);  and drain the queue as above.
 *
 * Both must run with the other masked (same interrupt priority, or the
 * receive polled from the main loop with the sample interrupt off meanwhile):
 * the core is not reentrant.
 */
#ifndef HELI_HAL_H
#define HELI_HAL_H

#include <stdint.h>
#include "heli_fw.h"

/* Free-running microseconds, wrapping at 2^32. */
uint32_t hal_time_us(void);

/* The three quadrature counters (elevation, pitch, travel) into counts[]; returns 1 when they were
   read this sample, 0 when the encoder interface did not answer (a plant link that went silent, a
   decoder chip that did not respond): the core latches HELI_FAULT_ENCODER_SILENT after
   heli_fw_config.silent_samples of those in a row. */
int hal_read_encoders(int32_t counts[3]);

/* Motor current sense, front and back, mA (magnitude); a board without it writes 0s. */
void hal_read_current_ma(int32_t ma[2]);

/* Put the two motor voltages on the amplifiers (PWM duty from mV, the sign to the H-bridge). */
void hal_set_motors_mv(int32_t front_mv, int32_t back_mv);

/* One frame to the host (framed for UART0, or a CAN mailbox). */
void hal_send_frame(const heli_fw_frame *frame);

#endif /* HELI_HAL_H */
