# Makefile -- the rig firmware for the MPS2 AN385 (Cortex-M3) under qemu-system-arm; the rest is
# ../common/board.mk (the targets: all, size, cppcheck, clean; RIG= and OUT=).
BOARD_NAME := mps2-an385
ARCH       := -mcpu=cortex-m3 -mthumb
BOARD_SRC  := startup.c board.c cmsdk_uart.c
include ../common/board.mk
