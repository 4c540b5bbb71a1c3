/*
 * cpu.h -- the few Cortex-M instructions the board support needs, as inline assembly
 * (no CMSIS: nothing else of it is used).
 */
#ifndef BOARD_CPU_H
#define BOARD_CPU_H

#include <stdint.h>

static inline void cpu_irq_disable(void) { __asm__ volatile ("cpsid i" ::: "memory"); }
static inline void cpu_irq_enable(void)  { __asm__ volatile ("cpsie i" ::: "memory"); }
/* Sleep until an interrupt is pending (taken or not: with interrupts masked it still wakes). */
static inline void cpu_wfi(void)         { __asm__ volatile ("dsb\n\twfi" ::: "memory"); }
/* Mask interrupts and return the mask as it was; cpu_irq_restore() puts it back (nests, unlike
   cpu_irq_enable: a caller that had them masked keeps them masked). */
static inline uint32_t cpu_irq_save(void)
{
    uint32_t m;
    __asm__ volatile ("mrs %0, primask\n\tcpsid i" : "=r"(m) :: "memory");
    return m;
}
static inline void cpu_irq_restore(uint32_t m) { __asm__ volatile ("msr primask, %0" :: "r"(m) : "memory"); }

#endif /* BOARD_CPU_H */
