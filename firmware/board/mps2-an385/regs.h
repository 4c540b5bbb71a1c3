/*
 * regs.h -- the few MPS2 AN385 / Cortex-M3 registers this board support touches.
 *
 * Only here: nothing outside firmware/board/mps2-an385/ sees an address.  Values from ARM's
 * CMSDK APB UART and ARMv7-M (SysTick, NVIC, SCB) documentation, as QEMU 7.2 models them.
 */
#ifndef MPS2_REGS_H
#define MPS2_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))

/* The processor and SysTick clock of the AN385 image (and of QEMU's model of it). */
#define MPS2_SYSCLK_HZ 25000000u

/* CMSDK APB UARTs: UART0 the host link, UART1 the plant link (the PIL's stand-in for timers and PWM). */
#define UART0_BASE 0x40004000u
#define UART1_BASE 0x40005000u
#define UART_DATA(b)      REG32((b) + 0x00u)
#define UART_STATE(b)     REG32((b) + 0x04u)
#define UART_CTRL(b)      REG32((b) + 0x08u)
#define UART_INTSTATUS(b) REG32((b) + 0x0Cu)   /* write 1 to clear */
#define UART_BAUDDIV(b)   REG32((b) + 0x10u)
#define UART_STATE_TXFULL  (1u << 0)
#define UART_STATE_RXFULL  (1u << 1)
#define UART_STATE_TXOVR   (1u << 2)
#define UART_STATE_RXOVR   (1u << 3)
#define UART_CTRL_TXEN     (1u << 0)
#define UART_CTRL_RXEN     (1u << 1)
#define UART_CTRL_TXINTEN  (1u << 2)
#define UART_CTRL_RXINTEN  (1u << 3)
#define UART_INT_TX        (1u << 0)
#define UART_INT_RX        (1u << 1)

/* External interrupt numbers of the AN385 (QEMU hw/arm/mps2.c: RX n, TX n + 1). */
#define IRQ_UART0_RX 0u
#define IRQ_UART0_TX 1u
#define IRQ_UART1_RX 2u
#define IRQ_UART1_TX 3u

/* The FPGA's free-running counter (AN385 FPGAIO COUNTER, 0x40028018): counts the 25 MHz clock, wraps at
   2^32 (171 s).  QEMU computes it from its virtual clock when read, so it never loses time; SysTick's
   model reloads from the moment its late callback runs, and loses that lateness every tick. */
#define FPGAIO_COUNTER REG32(0x40028018u)

/* SysTick */
#define SYST_CSR REG32(0xE000E010u)
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)
#define SYST_CSR_ENABLE    (1u << 0)
#define SYST_CSR_TICKINT   (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2)   /* the processor clock */

/* NVIC and SCB */
#define NVIC_ISER0 REG32(0xE000E100u)
#define SCB_SHPR3  REG32(0xE000ED20u)   /* priority of SysTick [31:24], PendSV [23:16] */
#define NVIC_IPR(n) (*(volatile uint8_t *)(0xE000E400u + (n)))

#endif /* MPS2_REGS_H */
