/*
 * link.ld -- memory map of the Stellaris LM3S6965 (Cortex-M3) as qemu-system-arm -M lm3s6965evb models it.
 *
 * Code in the on-chip flash at 0x00000000 (the vector table must sit at 0: VTOR resets to 0), data and
 * stack in the SRAM at 0x20000000.  The regions are the budget of issue 18 (flash 32 KiB, RAM 8 KiB for
 * data, bss and stack together), not the part's 256 KiB and 64 KiB: an image that outgrows them fails
 * to link instead of failing on a lab's smaller microcontroller.
 */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 32K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 8K
}

/* The main stack: what -fstack-usage's deepest path needs (docs/firmware.md), with headroom. */
STACK_SIZE = 1536;

ENTRY(Reset_Handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    /* initialised data: stored after .text, copied to RAM by Reset_Handler */
    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /* the stack at the top of RAM, reserved so that the link fails when data + bss + stack do not fit */
    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        _sstack = .;
        . = . + STACK_SIZE;
        . = ALIGN(8);
        _estack = .;
    } > RAM

    /DISCARD/ : { *(.ARM.exidx*) }
}
