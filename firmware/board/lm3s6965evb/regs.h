/*
 * regs.h -- the few Stellaris LM3S6965 / Cortex-M3 registers this board support touches.
 *
 * Only here: nothing outside firmware/board/lm3s6965evb/ sees an address.  Values from TI's LM3S6965
 * data sheet and ARMv7-M (SysTick, NVIC, SCB), as QEMU 7.2's lm3s6965evb models them (hw/arm/stellaris.c,
 * hw/char/pl011.c).
 */
#ifndef LM3S_REGS_H
#define LM3S_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))

/* System control: the clock tree and the peripherals' clock gates. */
#define SYSCTL_RIS   REG32(0x400FE050u)   /* raw interrupt status: PLLLRIS, the PLL locked */
#define SYSCTL_MISC  REG32(0x400FE058u)   /* write 1 to clear RIS bits */
#define SYSCTL_RCC   REG32(0x400FE060u)
#define SYSCTL_RCGC1 REG32(0x400FE104u)   /* run-mode clock gates: UARTs, timers */
#define SYSCTL_RCGC2 REG32(0x400FE108u)   /* run-mode clock gates: GPIO ports */
#define SYSCTL_RIS_PLLLRIS   (1u << 6)
#define RCC_MOSCDIS          (1u << 0)
#define RCC_OSCSRC_MASK      (3u << 4)    /* 0: the main oscillator */
#define RCC_XTAL_MASK        (0xFu << 6)
#define RCC_XTAL_8MHZ        (0xEu << 6)  /* the EVB's crystal */
#define RCC_BYPASS           (1u << 11)
#define RCC_OEN              (1u << 12)   /* 1: the PLL's output disabled */
#define RCC_PWRDN            (1u << 13)   /* 1: the PLL powered down */
#define RCC_USESYSDIV        (1u << 22)
#define RCC_SYSDIV_SHIFT     23u
#define RCC_SYSDIV_MASK      (0xFu << RCC_SYSDIV_SHIFT)
#define RCGC1_UART0          (1u << 0)
#define RCGC1_UART1          (1u << 1)
#define RCGC1_TIMER0         (1u << 16)
#define RCGC2_GPIOA          (1u << 0)
#define RCGC2_GPIOD          (1u << 3)

/* The processor clock: the 200 MHz PLL / (SYSDIV + 1), SYSDIV 3 (QEMU computes it from RCC's SYSDIV alone). */
#define LM3S_SYSDIV    3u
#define LM3S_SYSCLK_HZ 50000000u

/* GPIO: the UARTs' pins to their alternate function (U0Rx/U0Tx on PA0/PA1, U1Rx/U1Tx on PD2/PD3). */
#define GPIOA_BASE 0x40004000u
#define GPIOD_BASE 0x40007000u
#define GPIO_AFSEL(b) REG32((b) + 0x420u)
#define GPIO_DEN(b)   REG32((b) + 0x51Cu)

/* PL011 UARTs: UART0 the host link, UART1 the plant link (the PIL's stand-in for timers and PWM). */
#define UART0_BASE 0x4000C000u
#define UART1_BASE 0x4000D000u
#define UART_DR(b)   REG32((b) + 0x000u)
#define UART_FR(b)   REG32((b) + 0x018u)
#define UART_IBRD(b) REG32((b) + 0x024u)
#define UART_FBRD(b) REG32((b) + 0x028u)
#define UART_LCRH(b) REG32((b) + 0x02Cu)
#define UART_CTL(b)  REG32((b) + 0x030u)
#define UART_IFLS(b) REG32((b) + 0x034u)
#define UART_IM(b)   REG32((b) + 0x038u)
#define UART_MIS(b)  REG32((b) + 0x040u)
#define UART_ICR(b)  REG32((b) + 0x044u)
#define UART_DR_OE      (1u << 11)        /* a received byte was lost before this one (FIFO full) */
#define UART_FR_RXFE    (1u << 4)
#define UART_FR_TXFF    (1u << 5)
#define UART_FR_TXFE    (1u << 7)
#define UART_LCRH_FEN   (1u << 4)         /* the 16-byte FIFOs (off: one byte each way) */
#define UART_LCRH_WLEN8 (3u << 5)
#define UART_CTL_UARTEN (1u << 0)
#define UART_CTL_TXE    (1u << 8)
#define UART_CTL_RXE    (1u << 9)
#define UART_INT_RX     (1u << 4)
#define UART_INT_TX     (1u << 5)
#define UART_INT_RT     (1u << 6)         /* receive timeout: bytes below the FIFO level, the line idle */

/* General-purpose timer 0, timer A: the sample instants (32-bit periodic). */
#define TIMER0_BASE 0x40030000u
#define TIMER_CFG(b)   REG32((b) + 0x000u)
#define TIMER_TAMR(b)  REG32((b) + 0x004u)
#define TIMER_CTL(b)   REG32((b) + 0x00Cu)
#define TIMER_IMR(b)   REG32((b) + 0x018u)
#define TIMER_MIS(b)   REG32((b) + 0x020u)
#define TIMER_ICR(b)   REG32((b) + 0x024u)
#define TIMER_TAILR(b) REG32((b) + 0x028u)
#define TIMER_CFG_32BIT     0u
#define TIMER_TAMR_PERIODIC 2u
#define TIMER_CTL_TAEN      (1u << 0)
#define TIMER_TATO          (1u << 0)     /* timer A time-out (IMR, MIS, ICR) */

/* External interrupt numbers of the LM3S6965 (QEMU hw/arm/stellaris.c: UARTs 5, 6; timer 0A 19). */
#define IRQ_UART0  5u
#define IRQ_UART1  6u
#define IRQ_TIMER0A 19u

/* SysTick: free-running from the processor clock, never an interrupt (board.c, the clock). */
#define SYST_CSR REG32(0xE000E010u)
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)
#define SYST_CSR_ENABLE    (1u << 0)
#define SYST_CSR_CLKSOURCE (1u << 2)      /* the processor clock (the LM3S6965 has no other in QEMU) */
#define SYST_MASK          0x00FFFFFFu    /* a 24-bit down-counter */

/* NVIC */
#define NVIC_ISER0 REG32(0xE000E100u)
#define NVIC_IPR(n) (*(volatile uint8_t *)(0xE000E400u + (n)))

#endif /* LM3S_REGS_H */
