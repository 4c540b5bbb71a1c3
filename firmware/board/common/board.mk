# board.mk -- the part of a board's Makefile every Cortex-M board shares: the toolchain, the flags, the
# sources that are not the board's (core, codec, application, firmware/board/common), the configuration
# from a rig file, the image, `size` and `cppcheck`.
#
# A board's Makefile sets, then includes this file:
#   BOARD_NAME  the board folder's name (the build goes to firmware/build/$(BOARD_NAME) unless OUT= is given)
#   ARCH        the processor flags (e.g. -mcpu=cortex-m3 -mthumb)
#   BOARD_SRC   the board's own sources, names relative to its folder (startup, drivers, board.c)
# and keeps link.ld in its folder.
#
#   make -C firmware/board/<board>                 -> firmware/build/<board>/heli-fw.elf (+ .bin, .map)
#   make -C firmware/board/<board> RIG=my.toml     the configuration from a rig file (needs the
#                                                  project's Python: python -m firmware_sim.board_config)
#   make -C firmware/board/<board> size            arm-none-eabi-size and the deepest stack (stack.txt)
#   make -C firmware/board/<board> cppcheck        the static analysis of the board and the application
#
# Toolchain: Debian's gcc-arm-none-eabi (12.2).  No libc: -nostdlib with libgcc for the compiler's
# own helpers; memcpy/memset/memcmp come from common/mem.c.
COMMON  := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
BOARD   := $(abspath $(dir $(firstword $(MAKEFILE_LIST))))
ROOT    := $(abspath $(COMMON)/../../..)
FW      := $(ROOT)/firmware
OUT     ?= $(FW)/build/$(BOARD_NAME)
CROSS   ?= arm-none-eabi-
CC      := $(CROSS)gcc
SIZE    := $(CROSS)size
OBJCOPY := $(CROSS)objcopy
PYTHON  ?= $(if $(wildcard $(ROOT)/.venv/bin/python),$(ROOT)/.venv/bin/python,python3)
RIG     ?=

CFLAGS  := $(ARCH) -std=c99 -Wall -Wextra -Werror -Os -ffreestanding -fno-common -fno-tree-loop-distribute-patterns \
           -ffunction-sections -fdata-sections -fstack-usage -fcallgraph-info=su \
           -I$(OUT)/include -I$(FW)/app -I$(FW)/core -I$(FW)/codec -I$(BOARD) -I$(COMMON)
CFLAGS  += $(EXTRA_CFLAGS)
LDFLAGS := $(ARCH) -nostdlib -T $(BOARD)/link.ld -Wl,--gc-sections -Wl,-Map=$(OUT)/heli-fw.map
LDLIBS  := -lgcc

CORE_SRC   := $(FW)/core/heli_fw.c
CODEC_SRC  := $(FW)/codec/heli_rig.c $(FW)/codec/heli_framing.c
APP_SRC    := $(FW)/app/main.c
COMMON_SRC := $(COMMON)/plant_link.c $(COMMON)/mem.c
OWN_SRC    := $(addprefix $(BOARD)/,$(BOARD_SRC))
SRC := $(CORE_SRC) $(CODEC_SRC) $(APP_SRC) $(OWN_SRC) $(COMMON_SRC)
# one flat object folder (every source's name is unique): the .su / .ci files sit together
OBJ := $(addprefix $(OUT)/obj/,$(notdir $(SRC:.c=.o)))
vpath %.c $(sort $(dir $(SRC)))

ELF := $(OUT)/heli-fw.elf

.PHONY: all size cppcheck clean config
all: $(ELF) $(OUT)/heli-fw.bin

# The configuration: a rig file's, generated into the build folder, or the committed default
# (app/rig_config_default.h, the Quanser rig with FirmwareConfig's defaults).
$(OUT)/include/rig_config.h: $(if $(RIG),$(RIG) FORCE,$(FW)/app/rig_config_default.h)
	@mkdir -p $(@D)
	$(if $(RIG),cd $(ROOT) && $(PYTHON) -m firmware_sim.board_config --config $(abspath $(RIG)) --out $@.tmp,cp $(FW)/app/rig_config_default.h $@.tmp)
	@cmp -s $@.tmp $@ && rm $@.tmp || mv $@.tmp $@   # unchanged: nothing rebuilt
FORCE:

$(OUT)/obj/%.o: %.c $(OUT)/include/rig_config.h
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) -MMD -MP -c $< -o $@

$(ELF): $(OBJ) $(BOARD)/link.ld
	$(CC) $(LDFLAGS) $(OBJ) $(LDLIBS) -o $@

$(OUT)/heli-fw.bin: $(ELF)
	$(OBJCOPY) -O binary $< $@

size: $(ELF)
	$(SIZE) $(ELF)
	$(PYTHON) $(COMMON)/stack_depth.py $(OUT)/obj > $(OUT)/stack.txt
	cat $(OUT)/stack.txt

cppcheck:
	cppcheck --quiet --error-exitcode=1 --enable=warning,style,performance,portability --std=c99 \
	    --inline-suppr -I$(FW)/app -I$(FW)/core -I$(FW)/codec -I$(BOARD) -I$(COMMON) -I$(OUT)/include \
	    $(APP_SRC) $(COMMON_SRC) $(OWN_SRC)

clean:
	rm -rf $(OUT)

-include $(OBJ:.o=.d)
