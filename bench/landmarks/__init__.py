"""Landmark files used by the transfer benchmark, and the scripts that made them."""
