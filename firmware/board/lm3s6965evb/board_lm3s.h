/*
 * board_lm3s.h -- the LM3S6965 board support's own entry points: the interrupt handlers the vector
 * table (startup.c) names, and the safe stop every unexpected exception ends in.
 */
#ifndef BOARD_LM3S_H
#define BOARD_LM3S_H

#include <stdint.h>

void UART0_Handler(void);
void UART1_Handler(void);
void Timer0A_Handler(void);

/* Motors to 0 V (told to the plant link once, by polling), interrupts off, parked.  `why` is the
   exception number (3 HardFault...) or 0xFF for a return from main. */
void board_fault(uint8_t why) __attribute__((noreturn));

#endif /* BOARD_LM3S_H */
