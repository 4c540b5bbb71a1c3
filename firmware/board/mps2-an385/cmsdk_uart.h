/*
 * cmsdk_uart.h -- ARM CMSDK APB UART driver: interrupt-fed receive ring, polled transmit ring.
 *
 * Why rings: the CMSDK UART holds one byte each way.  Receive is taken by the RX interrupt into a
 * ring the main loop drains (a byte is never lost while the main loop is busy with a sample);
 * transmit is queued whole frames at a time and pumped from the main loop, with the TX interrupt
 * enabled only while the line is busy, to wake the loop when it frees.  A frame that does not fit
 * the transmit ring is dropped whole and counted: a host that stops reading never stalls the rig.
 * Ring sizes are powers of two (index masks), fixed at compile time by the caller's buffers.
 */
#ifndef CMSDK_UART_H
#define CMSDK_UART_H

#include <stdint.h>

typedef struct {
    uint32_t base;
    uint8_t *rx;                 /* receive ring, rx_mask + 1 bytes */
    uint8_t *tx;                 /* transmit ring, tx_mask + 1 bytes */
    uint16_t rx_mask, tx_mask;
    volatile uint16_t rx_head;   /* written by the RX interrupt only */
    uint16_t rx_tail;            /* written by the main loop only */
    uint16_t tx_head, tx_tail;   /* main loop only */
    volatile uint32_t rx_dropped;/* bytes lost to a full receive ring */
    uint32_t tx_dropped;         /* frames dropped whole for a full transmit ring */
} cmsdk_uart;

/* Enable TX and RX, the RX interrupt, at sysclk / bauddiv baud (QEMU ignores the rate but wants
   bauddiv >= 16).  rx_size and tx_size: powers of two, at most 32768. */
void cmsdk_uart_init(cmsdk_uart *u, uint32_t base, uint32_t bauddiv, uint8_t *rx, uint16_t rx_size,
                     uint8_t *tx, uint16_t tx_size);

/* The RX and TX interrupt bodies (the vector table's handlers call them). */
void cmsdk_uart_rx_isr(cmsdk_uart *u);
void cmsdk_uart_tx_isr(cmsdk_uart *u);

/* Up to n received bytes into buf; how many. */
uint16_t cmsdk_uart_read(cmsdk_uart *u, uint8_t *buf, uint16_t n);
/* Bytes waiting in the receive ring. */
uint16_t cmsdk_uart_rx_pending(const cmsdk_uart *u);

/* Queue n bytes as one unit: 1 queued, 0 dropped whole (no room).  Then pumps. */
int cmsdk_uart_write(cmsdk_uart *u, const uint8_t *data, uint16_t n);
/* Move queued bytes to the line while it takes them (never waits). */
void cmsdk_uart_pump(cmsdk_uart *u);
/* Bytes still queued for transmission. */
uint16_t cmsdk_uart_tx_pending(const cmsdk_uart *u);

#endif /* CMSDK_UART_H */
