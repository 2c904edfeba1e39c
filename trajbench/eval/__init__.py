"""Numbers from predictions: metrics, the evaluation loop, bootstrap intervals, provenance
and the typed run records."""
