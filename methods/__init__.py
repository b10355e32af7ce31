"""Built-in methods: one module or small package per method family. Each solver is declared
under the entry-point group ``heatbench.solvers`` in ``pyproject.toml``, registers itself when
its module is imported, and imports its back end (skfem, dolfinx) only inside the solver."""
