"""Ground truth: kernels, the exact S1/S2 blocks and ExactBlocks (``integrals``), the exact vertex cone
(``cone``), the per-triangle mesh reference (``reference``) and Algorithm 1's core for one cone (``core``)."""
