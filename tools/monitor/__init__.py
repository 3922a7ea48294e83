"""``trike monitor``: a live terminal view of a trike bus or a log."""
