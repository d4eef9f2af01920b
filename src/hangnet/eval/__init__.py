"""Evaluation (paper, section 4): Table 1, Figs. 4-6, and more, written as a report."""
