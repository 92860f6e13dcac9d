# Reference integration of the generated RAM controller (Panda, welding scenario).
#   make            build ./panda_weld (objects and executable under $(BUILD), default .)
#   make run        build and run the 10 s closed loop
#   make clean      remove what the build made
#   make BUILD=/tmp/panda-build   build out of tree
GEN ?= ../../generated/panda
BUILD ?= .
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
LDLIBS ?= -lm

SRCS := main.c $(GEN)/panda_model.c $(GEN)/panda_ram.c $(GEN)/panda_plant.c
OBJS := $(addprefix $(BUILD)/,$(notdir $(SRCS:.c=.o)))
HDRS := $(GEN)/panda_model.h $(GEN)/panda_ram.h $(GEN)/panda_plant.h $(GEN)/panda_gains.h
EXE := $(BUILD)/panda_weld

.PHONY: all run clean

all: $(EXE)

$(EXE): $(OBJS)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(OBJS) $(LDLIBS)

$(BUILD)/main.o: main.c $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -I$(GEN) -c -o $@ $<

$(BUILD)/%.o: $(GEN)/%.c $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -I$(GEN) -c -o $@ $<

$(BUILD):
	mkdir -p $@

run: $(EXE)
	$(EXE)

clean:
	rm -f $(OBJS) $(EXE)
