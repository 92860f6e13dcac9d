# POSIX real-time loop around the generated paper arm controller (examples/rt_loop).
#   make            build ./rt_loop (objects and executable under $(BUILD), default .)
#   make run        build and run the 10 s loop (SCHED_FIFO and mlockall where permitted)
#   make clean      remove what the build made
#   make BUILD=/tmp/rt-build   build out of tree
GEN ?= ../../generated/paper_arm
BUILD ?= .
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
LDLIBS ?= -lm

SRCS := main.c $(GEN)/paper_arm_model.c $(GEN)/paper_arm_ram.c $(GEN)/paper_arm_plant.c
OBJS := $(addprefix $(BUILD)/,$(notdir $(SRCS:.c=.o)))
HDRS := $(GEN)/paper_arm_model.h $(GEN)/paper_arm_ram.h $(GEN)/paper_arm_plant.h $(GEN)/paper_arm_gains.h
EXE := $(BUILD)/rt_loop

.PHONY: all run clean

all: $(EXE)

$(EXE): $(OBJS)
	$(CC) $(CFLAGS) -pthread $(LDFLAGS) -o $@ $(OBJS) $(LDLIBS)

$(BUILD)/main.o: main.c $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -pthread -I$(GEN) -c -o $@ $<

$(BUILD)/%.o: $(GEN)/%.c $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -I$(GEN) -c -o $@ $<

$(BUILD):
	mkdir -p $@

run: $(EXE)
	$(EXE)

clean:
	rm -f $(OBJS) $(EXE)
