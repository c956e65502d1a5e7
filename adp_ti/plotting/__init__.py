"""Figures (matplotlib, Agg backend): the only package of adp_ti that imports matplotlib."""
