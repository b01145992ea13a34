"""Runtime: scene file + tables file -> gamma, grad gamma (numpy, numba, h5py only)."""
