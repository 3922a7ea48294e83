"""Log handling: reading candump/ASC/BLF logs, batch decoding, analysis and replay."""
