"""Figures: the paper's Fig. 3 and Fig. 4 (issue 9: in progress)."""
