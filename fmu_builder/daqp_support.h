/* What DAQP's build takes from us (fmu_builder/daqp.py): the allocator its sources are rewritten to use, and the
 * count of its iterations that the generated code reports after each solve.
 *
 * The allocator is a static arena, so that a QP solve takes no memory from the heap. DAQP allocates its workspace when a solve sets up and frees all of it
 * when the solve ends; the arena is emptied when its last block is freed, so every solve starts from an empty
 * arena. A request that does not fit returns NULL (ppc_daqp_arena_overflowed() then says so). */
#ifndef PPC_DAQP_SUPPORT_H
#define PPC_DAQP_SUPPORT_H

#include <stddef.h>

/* PPC_DAQP_ARENA_BYTES: the bytes the largest QP of this model needs, written by the build
 * (fmu_builder/daqp.py, arena_bytes) from the QPs' sizes in the generated code. */
#include "daqp_arena_size.h"

/* Storage that each thread has its own of, where the compiler has it: the arena, and the solver's scratch in
 * the generated code (rewritten to use it), so that instances stepped on two threads share nothing. */
#if defined(__GNUC__) && !defined(PPC_DAQP_SINGLE_THREAD)
#define PPC_THREAD_LOCAL __thread
#else
#define PPC_THREAD_LOCAL
#endif

void *ppc_daqp_malloc(size_t bytes);
void ppc_daqp_free(void *block);
/* The most bytes in use at once since the program started, and the blocks in use now (0 between solves). */
size_t ppc_daqp_arena_peak(void);
size_t ppc_daqp_arena_blocks(void);
/* 1 once a request did not fit. */
int ppc_daqp_arena_overflowed(void);

/* The iterations of the solve just made (called by the generated code); the most of one solve since the program
 * started, on this thread; and the most since the last call of ppc_daqp_take_iterations (0 if none), which
 * starts the count again. */
void ppc_daqp_count_iterations(int iterations);
int ppc_daqp_max_iterations(void);
int ppc_daqp_take_iterations(void);

#endif
