"""Built-in problems. Each module in :data:`MODULES` registers its problems when imported."""

MODULES: tuple[str, ...] = ("slab", "mixed2d", "plate", "nonlinear", "cube")
