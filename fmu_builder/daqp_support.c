/* The arena for DAQP's allocations and the count of its iterations (see daqp_support.h), one of each per thread
 * (PPC_THREAD_LOCAL). */
#include "daqp_support.h"

#define PPC_ALIGN 16

static PPC_THREAD_LOCAL union {
    unsigned char bytes[PPC_DAQP_ARENA_BYTES];
    double alignment; /* a double's alignment at least; blocks are rounded to PPC_ALIGN within */
} arena;
static PPC_THREAD_LOCAL size_t used, blocks, peak;
static PPC_THREAD_LOCAL int overflowed, most_iterations, recent_iterations;

void *ppc_daqp_malloc(size_t bytes)
{
    size_t start = (used + (PPC_ALIGN - 1)) & ~(size_t)(PPC_ALIGN - 1);
    if (start > PPC_DAQP_ARENA_BYTES || bytes > PPC_DAQP_ARENA_BYTES - start) {
        overflowed = 1;
        return NULL;
    }
    used = start + bytes;
    ++blocks;
    if (used > peak)
        peak = used;
    return arena.bytes + start;
}

void ppc_daqp_free(void *block)
{
    if (block == NULL || blocks == 0)
        return;
    if (--blocks == 0)
        used = 0;
}

size_t ppc_daqp_arena_peak(void) { return peak; }
size_t ppc_daqp_arena_blocks(void) { return blocks; }
int ppc_daqp_arena_overflowed(void) { return overflowed; }

void ppc_daqp_count_iterations(int iterations)
{
    if (iterations > most_iterations)
        most_iterations = iterations;
    if (iterations > recent_iterations)
        recent_iterations = iterations;
}

int ppc_daqp_max_iterations(void) { return most_iterations; }

int ppc_daqp_take_iterations(void)
{
    int taken = recent_iterations;
    recent_iterations = 0;
    return taken;
}
