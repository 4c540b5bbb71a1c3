/*
 * startup.c -- vector table and reset for the MPS2 AN385 (Cortex-M3), no libc start-up code.
 *
 * Reset copies .data from flash and zeroes .bss (link.ld's symbols), then calls main().  Every
 * exception this firmware does not expect (a fault, a stray interrupt) goes to board_fault(): the
 * motors to 0 V and the processor parked, the rig's safe stop when its own code has gone wrong.
 */
#include <stddef.h>
#include <stdint.h>

#include "board_mps2.h"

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

/* Cortex-M3 system exceptions, then the AN385's interrupts 0..31 (QEMU hw/arm/mps2.c). */
typedef void (*vector)(void);

__attribute__((section(".vectors"), used))
static const vector vectors[16 + 32] = {
    (vector)(uintptr_t)_estack,    /* initial main stack pointer */
    Reset_Handler,
    Default_Handler,               /* NMI */
    Default_Handler,               /* HardFault */
    Default_Handler,               /* MemManage */
    Default_Handler,               /* BusFault */
    Default_Handler,               /* UsageFault */
    0, 0, 0, 0,                    /* reserved */
    Default_Handler,               /* SVCall */
    Default_Handler,               /* DebugMonitor */
    0,                             /* reserved */
    Default_Handler,               /* PendSV */
    SysTick_Handler,
    UART0_RX_Handler,              /* IRQ 0 */
    UART0_TX_Handler,              /* IRQ 1 */
    UART1_RX_Handler,              /* IRQ 2 */
    UART1_TX_Handler,              /* IRQ 3 */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
};
