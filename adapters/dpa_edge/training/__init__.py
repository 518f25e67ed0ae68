"""The training wing: EDGE's objective and the training loop (``python -m dpa_edge.train``)."""
