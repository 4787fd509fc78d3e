# Builds libpaper_input_nlp.so and libpaper_input_nlp.a from the generated sources (pacgen 0.1.0).
# pacgen's own C is compiled with -Wall -Wextra -Werror. Generated solver sources
# (paper_input_nlp_casadi.c, paper_input_nlp_st_stages.c) come from CasADi/OSQP code generators, whose output triggers
# unused-parameter/variable and sign-compare warnings under -Wextra: those files use
# GEN_CFLAGS, which silences exactly those warnings and does not use -Werror.
# OSQP's sources define global (hidden) functions such as osqp_solve: all objects are first
# linked into one relocatable object whose hidden symbols are made local (ld -r, objcopy
# --localize-hidden), so two generated rti controllers link into one program without clashes.
CC ?= gcc
AR ?= ar
LD ?= ld
OBJCOPY ?= objcopy
# The target's flags: the host's here; `pacgen build --target` passes a cross target's (pacgen/backends/targets.py).
ARCH_CFLAGS ?= -O2 -fPIC
OWN_CFLAGS = -std=c99 $(ARCH_CFLAGS) -fvisibility=hidden -Wall -Wextra -Werror -D_POSIX_C_SOURCE=199309L
GEN_CFLAGS = -std=c99 $(ARCH_CFLAGS) -fvisibility=hidden -Wall -Wextra -Wno-unused-parameter -Wno-unused-variable -Wno-unused-but-set-variable -Wno-unused-function -Wno-sign-compare -Wno-maybe-uninitialized
OWN = paper_input_nlp.c paper_input_nlp_sim.c
GEN = paper_input_nlp_casadi.c paper_input_nlp_st_stages.c
OBJ = $(OWN:.c=.o) $(GEN:.c=.o)

all: libpaper_input_nlp.so libpaper_input_nlp.a

$(OWN:.c=.o): %.o: %.c paper_input_nlp.h pacgen_rt.h
	$(CC) $(OWN_CFLAGS)  -c $< -o $@

$(GEN:.c=.o): %.o: %.c
	$(CC) $(GEN_CFLAGS)  -c $< -o $@

paper_input_nlp_all.o: $(OBJ)
	$(LD) -r -o $@ $(OBJ)
	$(OBJCOPY) --localize-hidden $@

libpaper_input_nlp.so: paper_input_nlp_all.o
	$(CC) -shared -o $@ paper_input_nlp_all.o -lm

libpaper_input_nlp.a: paper_input_nlp_all.o
	$(AR) rcs $@ paper_input_nlp_all.o

main: main.c libpaper_input_nlp.a
	$(CC) -std=c99 -O2 -Wall -Wextra -Werror -D_POSIX_C_SOURCE=199309L main.c libpaper_input_nlp.a -lm -o $@

clean:
	rm -f *.o osqp/src/*.o osqp/*.o libpaper_input_nlp.so libpaper_input_nlp.a main

.PHONY: all clean
