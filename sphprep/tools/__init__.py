"""Tools around the pipeline: every mesh builder (``scenes``), peer methods (``peers``), the error-vs-time
benchmark (``bench``), the stress suite (``check``) and the stiff hydrostatic tank (``hydrostatic_tank``)."""
