# make -C firmware [BUILD=dir]: the SocketCAN ECU stand-in and the host-test shared library.
# Nothing is committed from here; the tests build their own copies into a temp dir.
CC ?= cc
# -ffp-contract=off: no fused multiply-add, so the control law rounds as the Python reference
CFLAGS ?= -O2 -Wall -Wextra -ffp-contract=off
BUILD ?= build
CORE := sbw_e2e.c sbw_dbc.c sbw_ladrc.c sbw_node.c
HDRS := sbw_e2e.h sbw_dbc.h sbw_ladrc.h sbw_node.h

all: $(BUILD)/sbw_ecu $(BUILD)/libsbw_ecu.so

$(BUILD):
	mkdir -p $@

$(BUILD)/sbw_ecu: sbw_ecu.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ sbw_ecu.c $(CORE) -lm

$(BUILD)/libsbw_ecu.so: $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -shared -fPIC -o $@ $(CORE) -lm

clean:
	rm -rf $(BUILD)

.PHONY: all clean
