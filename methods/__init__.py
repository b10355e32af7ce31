"""Built-in methods. Each module in :data:`MODULES` registers its solvers when imported,
and imports its back end (skfem, dolfinx) only inside the solver that needs it."""

MODULES: tuple[str, ...] = ("fem_skfem", "fem_dolfinx", "efg", "particles.solvers")
