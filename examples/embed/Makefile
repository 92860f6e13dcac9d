# Reference integration of the generated RAM controller (paper_arm, paper scenario).
#   make            build ./embed (objects and executable under $(BUILD), default .)
#   make run        build and run the 10 s closed loop
#   make clean      remove what the build made
#   make BUILD=/tmp/embed-build   build out of tree
GEN ?= ../../generated/paper_arm
BUILD ?= .
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
LDLIBS ?= -lm

SRCS := main.c $(GEN)/paper_arm_model.c $(GEN)/paper_arm_ram.c $(GEN)/paper_arm_plant.c
OBJS := $(addprefix $(BUILD)/,$(notdir $(SRCS:.c=.o)))
HDRS := $(GEN)/paper_arm_model.h $(GEN)/paper_arm_ram.h $(GEN)/paper_arm_plant.h
EXE := $(BUILD)/embed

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
