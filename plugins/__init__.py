"""Mitsuba plugins of mi_claygs (installed as ``mi_claygs.plugins``).

Each module is thin: it registers a class built by :mod:`mi_claygs` for the
active variant. Use :func:`mi_claygs.register` rather than these directly.
"""
