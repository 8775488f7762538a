# make -C firmware          the ARM image (arm-none-eabi-gcc), with its flash and RAM use
# make -C firmware host     the portable core on a pseudo-terminal (build/host/teapluck-fw)
# make -C firmware fuzz     the receive path under ASan+UBSan, FUZZ_FRAMES frames (default 1e6)
# make -C firmware cppcheck static analysis of every source file
# Warnings are errors everywhere. No dynamic allocation: the link map has no heap.

CORE      := core/cobs.c core/crc16.c core/device.c core/motion.c
HOST      := host/main.c host/world.c
ARM       := stm32f405/startup.c stm32f405/board.c
WARN      := -Wall -Wextra -Werror -Wshadow -Wdouble-promotion -Wformat=2 -Wundef -Wconversion -Wno-sign-conversion
CROSS     ?= arm-none-eabi-
ARMFLAGS  := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
FUZZ_FRAMES ?= 1000000
FUZZ_SEED   ?= 1
HOSTCC    ?= cc
FUZZCC    ?= $(HOSTCC)

.PHONY: all arm host fuzz cppcheck clean
all: arm

arm: build/arm/teapluck-fw.elf
	@command -v $(CROSS)size >/dev/null
	@$(CROSS)size -A build/arm/teapluck-fw.elf | awk '\
	  $$1 ~ /^\.(isr_vector|text|ARM\.exidx)$$/ {flash += $$2} \
	  $$1 == ".data" {flash += $$2; ram += $$2} $$1 == ".bss" {ram += $$2} \
	  END {printf "teapluck-fw.elf: flash %d bytes (%.1f %% of 1024 KB), RAM %d bytes static (%.1f %% of 128 KB; the rest is stack)\n", \
	       flash, flash * 100 / 1048576, ram, ram * 100 / 131072}'

build/arm/teapluck-fw.elf: $(CORE) $(ARM) $(wildcard core/*.h hal/*.h stm32f405/*.h) stm32f405/stm32f405.ld
	@command -v $(CROSS)gcc >/dev/null || { echo "firmware: $(CROSS)gcc not found: apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi" >&2; exit 1; }
	@mkdir -p build/arm
	$(CROSS)gcc -std=c11 -O2 -g $(ARMFLAGS) $(WARN) -ffunction-sections -fdata-sections \
	  -nostartfiles -Wl,--gc-sections -Wl,-Map=build/arm/teapluck-fw.map -T stm32f405/stm32f405.ld \
	  --specs=nano.specs --specs=nosys.specs -o $@ $(CORE) $(ARM) -lm
	$(CROSS)objcopy -O binary $@ build/arm/teapluck-fw.bin

host: build/host/teapluck-fw

build/host/teapluck-fw: $(CORE) $(HOST) $(wildcard core/*.h hal/*.h host/*.h)
	@mkdir -p build/host
	$(HOSTCC) -std=c11 -O2 -g $(WARN) -o $@ $(CORE) $(HOST) -lm

build/host/fuzz-rx: $(CORE) host/fuzz.c host/world.c $(wildcard core/*.h hal/*.h host/*.h)
	@mkdir -p build/host
	$(FUZZCC) -std=c11 -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -fno-omit-frame-pointer $(WARN) -o $@ $(CORE) host/fuzz.c host/world.c -lm

fuzz: build/host/fuzz-rx
	./build/host/fuzz-rx $(FUZZ_FRAMES) $(FUZZ_SEED)

cppcheck:
	cppcheck --quiet --error-exitcode=1 --enable=warning,style,performance,portability \
	  --std=c11 --inline-suppr --suppress=missingIncludeSystem -I core -I hal \
	  $(CORE) $(HOST) $(ARM) host/fuzz.c

clean:
	rm -rf build
