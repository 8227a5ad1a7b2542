# Firmware builds (called by the top-level Makefile: make firmware, make firmware-test, make firmware-qemu).
# Output goes to $(OUT) (default ../build/firmware), never into the source tree.
OUT ?= ../build/firmware
CROSS ?= arm-none-eabi-
CC_ARM := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
SIZE := $(CROSS)size
HOSTCC ?= gcc

CORE := core/fw_core.c core/fw_proto.c
CORE_H := core/fw_core.h core/fw_proto.h core/fw_board_config.h
COMMON := hal/common/startup_cm3.c
WARN := $(EXTRA_CFLAGS) -std=c99 -Wall -Wextra -Werror -pedantic
ARM := -mcpu=cortex-m3 -mthumb -Os -ffunction-sections -fdata-sections -ffreestanding -g
LDARM := --specs=nano.specs -nostartfiles -Wl,--gc-sections -Lhal/common
SAN := -fsanitize=undefined,address -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1

FLASH_LIMIT := 65536
RAM_LIMIT := 20480

.PHONY: all f103 size-f103 qemu qemu-tests host-tests bench
all: f103

f103: size-f103
qemu: $(OUT)/softsmc-qemu.elf
qemu-tests: $(OUT)/core-tests-qemu.elf
host-tests: $(OUT)/core-tests-host

$(OUT)/softsmc-f103.elf: $(CORE) $(CORE_H) $(COMMON) hal/stm32f103/main.c hal/stm32f103/regs.h hal/stm32f103/pinmap.h hal/stm32f103/stm32f103c8.ld hal/common/cm3.ld.inc
	@mkdir -p $(OUT)
	$(CC_ARM) $(WARN) $(ARM) $(LDARM) -Thal/stm32f103/stm32f103c8.ld -Wl,-Map=$(OUT)/softsmc-f103.map -o $@ $(CORE) $(COMMON) hal/stm32f103/main.c
	$(OBJCOPY) -O binary $@ $(OUT)/softsmc-f103.bin
	$(OBJCOPY) -O ihex $@ $(OUT)/softsmc-f103.hex

# the size report, on every make firmware (also when the image is up to date); fails over the C8's limits
size-f103: $(OUT)/softsmc-f103.elf
	@$(SIZE) $<
	@$(SIZE) -A $< | awk -v fl=$(FLASH_LIMIT) -v rl=$(RAM_LIMIT) \
	  '$$1==".isr_vector"||$$1==".text"||$$1==".ARM.exidx"{f+=$$2} $$1==".data"{f+=$$2;r+=$$2} $$1==".bss"||$$1=="._stack"{r+=$$2} \
	   END{printf "flash %d of %d bytes (%.1f %%), RAM %d of %d bytes (%.1f %%) incl. stack\n",f,fl,100*f/fl,r,rl,100*r/rl; \
	       if(f>fl||r>rl){print "error: the image does not fit the STM32F103C8 (64 KB flash, 20 KB RAM)"; exit 1}}'

$(OUT)/softsmc-qemu.elf: $(CORE) $(CORE_H) $(COMMON) hal/qemu/main.c hal/stm32f103/regs.h hal/qemu/stm32f100rb.ld hal/common/cm3.ld.inc
	@mkdir -p $(OUT)
	$(CC_ARM) $(WARN) $(ARM) $(LDARM) -Thal/qemu/stm32f100rb.ld -o $@ $(CORE) $(COMMON) hal/qemu/main.c
	@$(SIZE) $@

$(OUT)/core-tests-qemu.elf: $(CORE) $(CORE_H) $(COMMON) hal/qemu/semihost_tests.c tests/test_core.c tests/test_core.h hal/qemu/stm32f100rb.ld
	@mkdir -p $(OUT)
	$(CC_ARM) $(WARN) $(ARM) $(LDARM) -Thal/qemu/stm32f100rb.ld -o $@ $(CORE) $(COMMON) hal/qemu/semihost_tests.c tests/test_core.c
	@$(SIZE) $@

$(OUT)/core-tests-host: $(CORE) $(CORE_H) tests/test_core.c tests/test_core.h tests/host_main.c
	@mkdir -p $(OUT)
	$(HOSTCC) $(WARN) $(SAN) -o $@ $(CORE) tests/test_core.c tests/host_main.c

# the core's instructions and Cortex-M3 cycles per 1 ms tick, counted from QEMU's instruction trace by
# tools/m3cycles.py (see tests/bench_tick.c): scenario 0 "paper" (200 Hz), 1 "worst" (1000 Hz, a command a tick)
BENCH_SCENARIOS := paper worst
BENCH_N ?= 100
$(OUT)/bench-paper.elf: BENCH_DEF = -DBENCH_SCENARIO=0 -DBENCH_N=$(BENCH_N)u
$(OUT)/bench-worst.elf: BENCH_DEF = -DBENCH_SCENARIO=1 -DBENCH_N=$(BENCH_N)u
$(OUT)/bench-%.elf: $(CORE) $(CORE_H) $(COMMON) tests/bench_tick.c hal/qemu/stm32f100rb.ld
	@mkdir -p $(OUT)
	$(CC_ARM) $(WARN) $(ARM) $(LDARM) -Thal/qemu/stm32f100rb.ld $(BENCH_DEF) -o $@ $(CORE) $(COMMON) tests/bench_tick.c

bench: $(foreach s,$(BENCH_SCENARIOS),$(OUT)/bench-$(s).elf)
	@for s in $(BENCH_SCENARIOS); do \
	  qemu-system-arm -M stm32vldiscovery -display none -monitor none -serial none -singlestep -d exec,nochain \
	    -D $(OUT)/bench-$$s.log -semihosting-config enable=on,target=native -kernel $(OUT)/bench-$$s.elf \
	    || { echo "bench $$s: the core did not run the scenario (exit status $$?)"; exit 1; }; \
	  python3 tools/m3cycles.py $(OUT)/bench-$$s.elf $(OUT)/bench-$$s.log --label $$s --json $(OUT)/bench-$$s.json \
	    || exit 1; \
	  rm -f $(OUT)/bench-$$s.log; done
