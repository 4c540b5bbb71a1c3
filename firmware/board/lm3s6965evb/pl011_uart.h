/*
 * pl011_uart.h -- ARM PL011 UART driver (the LM3S6965's UARTs): FIFOs on, interrupt-fed receive ring,
 * polled transmit ring.
 *
 * Why the FIFOs: with them a PL011 takes 16 received bytes without the processor reading one, so an
 * emulator's I/O thread (QEMU's) delivers a frame's bytes back to back instead of waiting for the guest
 * to read each before it offers the next; without them it holds one byte.
 * Receive: the one interrupt line of the UART (receive, receive timeout) drains the FIFO into a ring the
 * main loop reads, so no byte is lost while the main loop is busy with a sample.  Transmit: whole frames
 * are queued and pumped into the FIFO from the main loop; the transmit interrupt is enabled only while
 * the FIFO is full, to wake the loop when it has room.  A frame that does not fit the transmit ring is
 * dropped whole and counted: a host that stops reading never stalls the rig.  Ring sizes are powers of
 * two (index masks), fixed at compile time by the caller's buffers.
 */
#ifndef PL011_UART_H
#define PL011_UART_H

#include <stdint.h>

typedef struct {
    uint32_t base;
    uint8_t *rx;                 /* receive ring, rx_mask + 1 bytes */
    uint8_t *tx;                 /* transmit ring, tx_mask + 1 bytes */
    uint16_t rx_mask, tx_mask;
    volatile uint16_t rx_head;   /* written by the interrupt only */
    uint16_t rx_tail;            /* written by the main loop only */
    uint16_t tx_head, tx_tail;   /* main loop only */
    volatile uint8_t tx_irq;     /* the transmit interrupt is enabled (the FIFO was found full) */
    volatile uint32_t rx_dropped;/* bytes lost to a full receive ring */
    volatile uint32_t rx_overrun;/* bytes the FIFO lost before the interrupt emptied it (DR's OE) */
    uint32_t tx_dropped;         /* frames dropped whole for a full transmit ring */
} pl011_uart;

/* 8N1 at the baud rate of the divisor ibrd + fbrd / 64 (sysclk / (16 x baud)), FIFOs on, TX and RX
   enabled, the receive interrupts on.  rx_size and tx_size: powers of two, at most 32768. */
void pl011_init(pl011_uart *u, uint32_t base, uint32_t ibrd, uint32_t fbrd, uint8_t *rx, uint16_t rx_size,
                uint8_t *tx, uint16_t tx_size);

/* The UART's interrupt body (the vector table's handler calls it). */
void pl011_isr(pl011_uart *u);

/* Up to n received bytes into buf; how many. */
uint16_t pl011_read(pl011_uart *u, uint8_t *buf, uint16_t n);
/* Bytes waiting in the receive ring. */
uint16_t pl011_rx_pending(const pl011_uart *u);

/* Queue n bytes as one unit: 1 queued, 0 dropped whole (no room).  Then pumps. */
int pl011_write(pl011_uart *u, const uint8_t *data, uint16_t n);
/* Move queued bytes to the transmit FIFO while it has room (never waits). */
void pl011_pump(pl011_uart *u);
/* Bytes still queued for transmission. */
uint16_t pl011_tx_pending(const pl011_uart *u);

#endif /* PL011_UART_H */
