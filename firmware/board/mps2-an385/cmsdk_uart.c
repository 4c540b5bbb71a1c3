/*
 * cmsdk_uart.c -- see cmsdk_uart.h.  Single producer / single consumer rings: the RX interrupt
 * writes rx_head, the main loop rx_tail, so neither needs a lock; the transmit ring is the main
 * loop's alone.
 */
#include "cmsdk_uart.h"
#include "cpu.h"
#include "regs.h"

void cmsdk_uart_init(cmsdk_uart *u, uint32_t base, uint32_t bauddiv, uint8_t *rx, uint16_t rx_size,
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
    u->tx_dropped = 0;
    UART_CTRL(base) = 0;
    UART_BAUDDIV(base) = bauddiv < 16u ? 16u : bauddiv;
    UART_INTSTATUS(base) = UART_INT_TX | UART_INT_RX;
    UART_CTRL(base) = UART_CTRL_TXEN | UART_CTRL_RXEN | UART_CTRL_RXINTEN;
}

void cmsdk_uart_rx_isr(cmsdk_uart *u)
{
    const uint32_t b = u->base;
    /* clear first, then empty: a byte landing after the last look raises the interrupt again */
    UART_INTSTATUS(b) = UART_INT_RX;
    while (UART_STATE(b) & UART_STATE_RXFULL) {
        const uint8_t c = (uint8_t)UART_DATA(b);
        const uint16_t h = u->rx_head;
        const uint16_t next = (uint16_t)((h + 1u) & u->rx_mask);
        if (next == u->rx_tail) {
            u->rx_dropped++;          /* the main loop fell a whole ring behind: the framing resyncs */
        } else {
            u->rx[h] = c;
            u->rx_head = next;
        }
    }
}

void cmsdk_uart_tx_isr(cmsdk_uart *u)
{
    /* the line took the byte it held: wake the main loop's pump (the return from this interrupt
       does), and stop interrupting until the pump finds the line busy again */
    UART_INTSTATUS(u->base) = UART_INT_TX;
    UART_CTRL(u->base) &= ~UART_CTRL_TXINTEN;
}

uint16_t cmsdk_uart_read(cmsdk_uart *u, uint8_t *buf, uint16_t n)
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

uint16_t cmsdk_uart_rx_pending(const cmsdk_uart *u)
{
    return (uint16_t)((u->rx_head - u->rx_tail) & u->rx_mask);
}

uint16_t cmsdk_uart_tx_pending(const cmsdk_uart *u)
{
    return (uint16_t)((u->tx_head - u->tx_tail) & u->tx_mask);
}

int cmsdk_uart_write(cmsdk_uart *u, const uint8_t *data, uint16_t n)
{
    const uint16_t room = (uint16_t)(u->tx_mask - cmsdk_uart_tx_pending(u));
    uint16_t i;
    if (n > room) {
        u->tx_dropped++;
        return 0;
    }
    for (i = 0; i < n; i++) {
        u->tx[u->tx_head] = data[i];
        u->tx_head = (uint16_t)((u->tx_head + 1u) & u->tx_mask);
    }
    cmsdk_uart_pump(u);
    return 1;
}

void cmsdk_uart_pump(cmsdk_uart *u)
{
    const uint32_t b = u->base;
    while (u->tx_tail != u->tx_head) {
        if (UART_STATE(b) & UART_STATE_TXFULL) {
            /* busy: have the TX interrupt wake us when it frees, then look once more in case it
               freed before the interrupt was enabled (that edge would be lost) */
            cpu_irq_disable();
            UART_CTRL(b) |= UART_CTRL_TXINTEN;
            cpu_irq_enable();
            if (UART_STATE(b) & UART_STATE_TXFULL)
                return;
        }
        UART_DATA(b) = u->tx[u->tx_tail];
        u->tx_tail = (uint16_t)((u->tx_tail + 1u) & u->tx_mask);
    }
}
