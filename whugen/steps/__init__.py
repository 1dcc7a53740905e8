"""The pipeline's steps, side by side: each plans its tasks, runs them through :mod:`whugen.parallel`, records
them in the output folder's journal and manifest, holds the folder's lock, and reports through a progress
callback (it never prints).

* :mod:`.render`  a flight plan and a scene -> the full-size set
* :mod:`.sample`  a scene -> the paper's coloured point grid
* :mod:`.imports` mesh files, OSGB productions, DSM rasters -> a scene store
* :mod:`.crop`    the full-size set -> multi-view units
* :mod:`.stereo`  the full-size set -> the stereo set
* :mod:`.export`  a set -> the MVSNet/BlendedMVS layout or a COLMAP model
"""
