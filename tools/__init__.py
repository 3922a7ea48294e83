"""tools"""
import dbc  # noqa: F401  (first, before python-can: see dbc/mf4_support.py)
