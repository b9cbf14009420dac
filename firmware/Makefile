# make -C firmware [BUILD=dir] [CC=compiler]: the SocketCAN ECU stand-in and the host-test shared library.
# Nothing is committed from here (.gitignore ignores firmware/build/); the tests build their own
# copies into a temp dir through this Makefile (make -C firmware BUILD=<tmp> ...).
CC ?= cc
# CFLAGS may be overridden (make CFLAGS=..., or from the environment); FW_CFLAGS may not, and
# comes last so that it wins: -std=c11 is the language the sources are written in, and
# -ffp-contract=off means no fused multiply-add, so the control law rounds as the Python reference.
CFLAGS ?= -O2 -Wall -Wextra -Werror
FW_CFLAGS := -std=c11 -ffp-contract=off
BUILD ?= build
PYTHON ?= python3
CORE := sbw_e2e.c sbw_dbc.c sbw_ladrc.c sbw_node.c
HDRS := sbw_e2e.h sbw_dbc.h sbw_ladrc.h sbw_node.h

all: ecu lib

ecu: $(BUILD)/sbw_ecu

lib: $(BUILD)/libsbw_ecu.so

$(BUILD):
	mkdir -p $@

$(BUILD)/sbw_ecu: sbw_ecu.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) $(FW_CFLAGS) -o $@ sbw_ecu.c $(CORE) -lm

$(BUILD)/libsbw_ecu.so: $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) $(FW_CFLAGS) -shared -fPIC -o $@ $(CORE) -lm

# The firmware's host tests (tests/nodes/test_firmware_host.py), run from the repo root. They need
# the Python package installed with its test extras (pip install -e ".[test]", in the PYTHON given
# here) and build their own copies of the firmware into a temp dir with this Makefile, with CC.
test:
	cd .. && $(PYTHON) -m pytest tests/nodes/test_firmware_host.py -q

clean:
	rm -rf $(BUILD)

.PHONY: all ecu lib test clean
