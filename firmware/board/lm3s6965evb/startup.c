/*
 * startup.c -- vector table and reset for the Stellaris LM3S6965 (Cortex-M3), no libc start-up code.
 *
 * Reset copies .data from flash and zeroes .bss (link.ld's symbols), then calls main().  Every
 * exception this firmware does not expect (a fault, a stray interrupt) goes to board_fault(): the
 * motors to 0 V and the processor parked, the rig's safe stop when its own code has gone wrong.
 */
#include <stddef.h>
#include <stdint.h>

#include "board_lm3s.h"

/* link.ld's symbols: only their addresses mean anything (arrays, so no pointer to one object is
   compared with another's) */
extern uint32_t _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _estack[];
int main(void);

void Reset_Handler(void);
void Default_Handler(void);

void Reset_Handler(void)
{
    const size_t n_data = (size_t)((uintptr_t)_edata - (uintptr_t)_sdata) / sizeof(uint32_t);
    const size_t n_bss = (size_t)((uintptr_t)_ebss - (uintptr_t)_sbss) / sizeof(uint32_t);
    size_t i;
    for (i = 0; i < n_data; i++)
        _sdata[i] = _sidata[i];
    for (i = 0; i < n_bss; i++)
        _sbss[i] = 0u;
    (void)main();
    board_fault(0xFFu);   /* main never returns; if it did, stop safely */
}

void Default_Handler(void)
{
    uint32_t ipsr;
    __asm__ volatile ("mrs %0, ipsr" : "=r"(ipsr));
    board_fault((uint8_t)ipsr);
}

/* Cortex-M3 system exceptions, then the LM3S6965's interrupts 0..47 (its data sheet's table 2-9; QEMU
   wires the UARTs to 5 and 6, timer 0A to 19). */
typedef void (*vector)(void);

#define D Default_Handler
__attribute__((section(".vectors"), used))
static const vector vectors[16 + 48] = {
    (vector)(uintptr_t)_estack,    /* initial main stack pointer */
    Reset_Handler,
    D,                             /* NMI */
    D,                             /* HardFault */
    D,                             /* MemManage */
    D,                             /* BusFault */
    D,                             /* UsageFault */
    0, 0, 0, 0,                    /* reserved */
    D,                             /* SVCall */
    D,                             /* DebugMonitor */
    0,                             /* reserved */
    D,                             /* PendSV */
    D,                             /* SysTick: free-running, never interrupts */
    D, D, D, D, D,                 /* IRQ 0-4: GPIO ports A-E */
    UART0_Handler,                 /* IRQ 5 */
    UART1_Handler,                 /* IRQ 6 */
    D, D, D, D, D, D, D, D, D, D, D, D,   /* IRQ 7-18 */
    Timer0A_Handler,               /* IRQ 19 */
    D, D, D, D, D, D, D, D, D, D,  /* IRQ 20-29 */
    D, D, D, D, D, D, D, D, D, D,  /* IRQ 30-39 */
    D, D, D, D, D, D, D, D,        /* IRQ 40-47 */
};
#undef D
