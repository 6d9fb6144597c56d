/* batch.cl -- B independent sequences in the same launches (issue 15 item 4; clpfpso.trackers.batch).
 *
 * With the program define CLPFPSO_BATCH=1 a kernel runs over a 2-D range whose dimension 1 is the sequence
 * (local size 1 there): it shifts each per-sequence buffer argument to its sequence's block with BATCH_SHIFT
 * (stride = the block's element count, written with the kernel's own n) and then runs exactly the code of one
 * sequence, so each sequence's numbers have the bits of a separate run.  Per-sequence blocks: everything of
 * n particles, the motion model's NDOF rows, the estimate record, the observation (per camera), the body
 * (BODY_PACKED_SIZE floats) and the camera rig (ncam camera blocks: each sequence its own subject and rig),
 * and the frame word block of BATCH_FRAME_WORDS uints = [frame, boost, corr x, corr y, key lo, key hi, 0, 0]:
 * the sequence's Philox key (its seed) comes from there (BATCH_KEY), so no kernel signature changes.  A swarm
 * block (g_best) has stride n (>= the swarm count), the fused raster's counters 2 n + 1.  Without CLPFPSO_BATCH
 * both macros are no-ops and the key is the kernel's scalar arguments. */
#ifndef CLPFPSO_BATCH_CL
#define CLPFPSO_BATCH_CL

#ifndef CLPFPSO_BATCH
#define CLPFPSO_BATCH 0
#endif

#if CLPFPSO_BATCH
#define BATCH_SEQ ((size_t)get_global_id(1))
#define BATCH_SHIFT(p, stride) ((p) += BATCH_SEQ * (size_t)(stride))
#define BATCH_FRAME_WORDS 8
#define BATCH_KEY(lo, hi, framep) ((uint2)((framep)[4], (framep)[5]))
#else
#define BATCH_SEQ ((size_t)0)
#define BATCH_SHIFT(p, stride) ((void)0)
#define BATCH_FRAME_WORDS 4
#define BATCH_KEY(lo, hi, framep) ((uint2)((lo), (hi)))
#endif

#endif /* CLPFPSO_BATCH_CL */
