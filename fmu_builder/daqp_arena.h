/* The allocator that DAQP's sources are rewritten to use (fmu_builder/daqp.py): a static arena, so that a QP
 * solve takes no memory from the heap. DAQP allocates its workspace when a solve sets up and frees all of it
 * when the solve ends; the arena is emptied when its last block is freed, so every solve starts from an empty
 * arena. A request that does not fit returns NULL (ppc_daqp_arena_overflowed() then says so). */
#ifndef PPC_DAQP_ARENA_H
#define PPC_DAQP_ARENA_H

#include <stddef.h>

/* Bytes of the arena: enough for DAQP 0.5.1 with n <= 50 variables and m <= 100 constraints (its workspace
 * needs at most about 8 (n m + n^2 + 12 m + 10 n) bytes); a build for smaller QPs may define less. */
#ifndef PPC_DAQP_ARENA_BYTES
#define PPC_DAQP_ARENA_BYTES 98304
#endif

void *ppc_daqp_malloc(size_t bytes);
void ppc_daqp_free(void *block);
/* The most bytes in use at once since the program started, and the blocks in use now (0 between solves). */
size_t ppc_daqp_arena_peak(void);
size_t ppc_daqp_arena_blocks(void);
/* 1 once a request did not fit. */
int ppc_daqp_arena_overflowed(void);

#endif
