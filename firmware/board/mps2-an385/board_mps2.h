/*
 * board_mps2.h -- the MPS2 AN385 board support's own entry points: the interrupt handlers the
 * vector table (startup.c) names, and the safe stop every unexpected exception ends in.
 */
#ifndef BOARD_MPS2_H
#define BOARD_MPS2_H

#include <stdint.h>

void SysTick_Handler(void);
void UART0_RX_Handler(void);
void UART0_TX_Handler(void);
void UART1_RX_Handler(void);
void UART1_TX_Handler(void);

/* Motors to 0 V (told to the plant link once, by polling), interrupts off, parked.  `why` is the
   exception number (3 HardFault...) or 0xFF for a return from main. */
void board_fault(uint8_t why) __attribute__((noreturn));

#endif /* BOARD_MPS2_H */
