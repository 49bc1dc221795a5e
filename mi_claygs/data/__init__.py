"""Datasets: cameras, the one :class:`Dataset` type, format loaders, synthetic scenes."""
