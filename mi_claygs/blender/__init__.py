"""Blender as the reference renderer: the conventions that make Cycles and Mitsuba agree, the
scene both render, running Cycles in a subprocess, and the comparison ``mi-claygs-validate``
reports.

==================  ==================================================================
``conventions``     the one place of the Blender ↔ Mitsuba conventions
``scene``           :class:`Scene` (meshes, materials, environment, cameras) for both
``sources``         SCENE arguments read into a Scene (datasets, XML, run folders)
``cycles_script``   the script Blender's own Python runs (imports nothing of ours)
``runner``          finding / setting up Blender, running a job, reading its EXRs
``compare``         per-view metrics (and the noise floor), the side-by-side pictures
``validation``      the whole validation into a report folder; ``report``: report.md
``dataset``         ``mi-claygs-synth --renderer blender``: a dataset rendered by Cycles
``probe``           the orientation probe scene and tiny test scenes
==================  ==================================================================
"""
