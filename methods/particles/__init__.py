"""What the particle methods share (spec sections 2 and 3 of the paper's method spec).

- :mod:`.kernels`: smoothing kernels (cubic spline, quintic spline, Wendland C2, Gaussian)
  with value, first and second radial derivative, normalised in 1D, 2D and 3D.
- :mod:`.particleset`: regular and irregular particle sets on any Box, with volumes and
  local spacings.
- :mod:`.neighbours`: cKDTree neighbour pairs with per-pair smoothing lengths.
- :mod:`.operators`: sparse gradient and Laplacian operators (FO-SSPH corrected gradient,
  plain SPH, Brookshaw, CSPM, MSPH).
- :mod:`.integrators`: one stepper per method (explicit Euler, RK4, theta, exponential) and
  the march to the output times.
- :mod:`.kernels_numba`, :mod:`.kernels_scipy`: the explicit Euler step of a linear system
  as a compiled kernel (numba) and as scipy's fused sparse mat-vec.
- :mod:`.solvers`: the registered solvers ``fo-ssph``, ``sph``, ``sph-brookshaw``, ``cspm``,
  ``msph``.
"""
