/*
 * pl011_uart.c -- see pl011_uart.h.  Single producer / single consumer rings: the interrupt writes
 * rx_head, the main loop rx_tail, so neither needs a lock; the transmit ring is the main loop's alone.
 */
#include "pl011_uart.h"
#include "cpu.h"
#include "regs.h"

#define PL011_FIFO 16u   /* bytes each way */

void pl011_init(pl011_uart *u, uint32_t base, uint32_t ibrd, uint32_t fbrd, uint8_t *rx, uint16_t rx_size,
                uint8_t *tx, uint16_t tx_size)
{
    u->base = base;
    u->rx = rx;
    u->tx = tx;
    u->rx_mask = (uint16_t)(rx_size - 1u);
    u->tx_mask = (uint16_t)(tx_size - 1u);
    u->rx_head = u->rx_tail = 0;
    u->tx_head = u->tx_tail = 0;
    u->rx_dropped = 0;
    u->rx_overrun = 0;
    u->tx_dropped = 0;
    u->tx_irq = 0;
    UART_CTL(base) = 0;                            /* disabled while it is set up */
    UART_IBRD(base) = ibrd;
    UART_FBRD(base) = fbrd;
    UART_LCRH(base) = UART_LCRH_WLEN8 | UART_LCRH_FEN;   /* after the divisor: this write latches it */
    UART_IFLS(base) = 0;                           /* interrupt levels: 1/8 full (RX), 1/8 empty (TX) */
    UART_ICR(base) = 0x7FFu;
    UART_IM(base) = UART_INT_RX | UART_INT_RT;
    UART_CTL(base) = UART_CTL_UARTEN | UART_CTL_TXE | UART_CTL_RXE;
}

void pl011_isr(pl011_uart *u)
{
    /* Each register access is a trip into the emulator (and a lock there): the receive interrupts
       need none beyond the FIFO's own, since emptying the FIFO clears them (receive below its level,
       timeout on empty); the transmit interrupt is looked at only while it is enabled. */
    const uint32_t b = u->base;
    while ((UART_FR(b) & UART_FR_RXFE) == 0u) {
        const uint32_t d = UART_DR(b);
        const uint16_t h = u->rx_head;
        const uint16_t next = (uint16_t)((h + 1u) & u->rx_mask);
        if (d & UART_DR_OE)
            u->rx_overrun++;          /* the FIFO was full before this byte: the framing resyncs */
        if (next == u->rx_tail) {
            u->rx_dropped++;          /* the main loop fell a whole ring behind: the framing resyncs */
        } else {
            u->rx[h] = (uint8_t)d;
            u->rx_head = next;
        }
    }
    if (u->tx_irq && (UART_MIS(b) & UART_INT_TX)) {
        /* the FIFO has room again: the return from this interrupt wakes the main loop's pump; stop
           interrupting until the pump finds the FIFO full again */
        UART_IM(b) = UART_INT_RX | UART_INT_RT;
        UART_ICR(b) = UART_INT_TX;
        u->tx_irq = 0;
    }
}

uint16_t pl011_read(pl011_uart *u, uint8_t *buf, uint16_t n)
{
    uint16_t got = 0;
    uint16_t t = u->rx_tail;
    const uint16_t h = u->rx_head;
    while (got < n && t != h) {
        buf[got++] = u->rx[t];
        t = (uint16_t)((t + 1u) & u->rx_mask);
    }
    u->rx_tail = t;
    return got;
}

uint16_t pl011_rx_pending(const pl011_uart *u)
{
    return (uint16_t)((u->rx_head - u->rx_tail) & u->rx_mask);
}

uint16_t pl011_tx_pending(const pl011_uart *u)
{
    return (uint16_t)((u->tx_head - u->tx_tail) & u->tx_mask);
}

int pl011_write(pl011_uart *u, const uint8_t *data, uint16_t n)
{
    const uint16_t room = (uint16_t)(u->tx_mask - pl011_tx_pending(u));
    uint16_t i;
    if (n > room) {
        u->tx_dropped++;
        return 0;
    }
    for (i = 0; i < n; i++) {
        u->tx[u->tx_head] = data[i];
        u->tx_head = (uint16_t)((u->tx_head + 1u) & u->tx_mask);
    }
    pl011_pump(u);
    return 1;
}

void pl011_pump(pl011_uart *u)
{
    /* the FIFO takes PL011_FIFO bytes after it was seen empty: one look at the flags for up to that
       many (QEMU's transmitter writes each byte out at once, so it is always empty there) */
    const uint32_t b = u->base;
    while (u->tx_tail != u->tx_head) {
        unsigned room;
        const uint32_t fr = UART_FR(b);
        if (fr & UART_FR_TXFF) {
            /* full: have the transmit interrupt wake us when it drains, then look once more in case it
               drained before the interrupt was enabled (that level crossing would be lost) */
            cpu_irq_disable();
            u->tx_irq = 1;
            UART_IM(b) = UART_INT_RX | UART_INT_RT | UART_INT_TX;
            cpu_irq_enable();
            if (UART_FR(b) & UART_FR_TXFF)
                return;
            room = 1u;
        } else {
            room = (fr & UART_FR_TXFE) ? PL011_FIFO : 1u;
        }
        while (room-- > 0u && u->tx_tail != u->tx_head) {
            UART_DR(b) = u->tx[u->tx_tail];
            u->tx_tail = (uint16_t)((u->tx_tail + 1u) & u->tx_mask);
        }
    }
}
