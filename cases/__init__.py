"""Built-in problems (one module each, declared under the entry-point group
``heatbench.problems``) and, in :mod:`cases.studies`, the studies as data beside their reports."""
