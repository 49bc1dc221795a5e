"""Mitsuba loads a scene's plugins on its thread pool: a surfels shape built beside a claygs
integrator deadlocked now and then (the shape's mesh update waited for kernels holding the GIL
that the integrator's first construction, which computes the DFG table, needed). The race is
open once per process (the table is cached after), so the loads run in fresh processes, each
with a timeout: a regression that hangs fails here instead of hanging the suite."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import mitsuba as mi, mi_claygs
from mi_claygs.resources import scene_path
mi_claygs.set_variant("llvm_ad_rgb")
mi.load_file(str(scene_path("metal_sphere")), res=8)
print("loaded")
"""

#: Fresh processes. The race's odds depend on the machine's load: 2 hangs in 14 loads of the
#: example scenes on a busy machine before the fix, none in 24 after; none in 10 on a quiet one
#: either way, so this catches a regression only some of the time.
PROCESSES = 6


def test_scenes_with_surfels_and_claygs_load_in_parallel_without_a_deadlock():
    for _ in range(PROCESSES):
        done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and "loaded" in done.stdout, done.stderr
