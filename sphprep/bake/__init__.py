"""exact -> tables: node values and B-spline coefficients (``tables``), the prefilter and the
numpy evaluator that validates what is stored (``spline``), residual supports and vertex shapes."""
from sphprep.bake.tables import (CROWDED_VERTEX, DEFAULT_RESOLUTION, DEFAULT_VALIDATION, MAX_VERTEX_SHAPES,
                                 bake_tables, measure_residual, parse_resolution)

__all__ = ["bake_tables", "measure_residual", "parse_resolution", "DEFAULT_RESOLUTION", "DEFAULT_VALIDATION", "CROWDED_VERTEX",
           "MAX_VERTEX_SHAPES"]
