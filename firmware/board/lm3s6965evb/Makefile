# Makefile -- the rig firmware for the Stellaris LM3S6965 (Cortex-M3), flown processor-in-the-loop under
# qemu-system-arm -M lm3s6965evb; the rest is ../common/board.mk (the targets: all, size, cppcheck,
# clean; RIG= and OUT=).
BOARD_NAME := lm3s6965evb
ARCH       := -mcpu=cortex-m3 -mthumb
BOARD_SRC  := startup.c board.c pl011_uart.c
include ../common/board.mk
