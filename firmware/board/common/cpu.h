/*
 * cpu.h -- the three Cortex-M instructions the board support needs, as inline assembly
 * (no CMSIS: nothing else of it is used).
 */
#ifndef BOARD_CPU_H
#define BOARD_CPU_H

static inline void cpu_irq_disable(void) { __asm__ volatile ("cpsid i" ::: "memory"); }
static inline void cpu_irq_enable(void)  { __asm__ volatile ("cpsie i" ::: "memory"); }
/* Sleep until an interrupt is pending (taken or not: with interrupts masked it still wakes). */
static inline void cpu_wfi(void)         { __asm__ volatile ("dsb\n\twfi" ::: "memory"); }

#endif /* BOARD_CPU_H */
