"""The human baseline (paper, 4.2.2): a labelling page, Table 2, and a dataset viewer.

All three run on one small local server (`hangnet.label.server`); see docs/labelling.md.
"""
