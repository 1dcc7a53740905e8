"""The on-disk contracts (PNG, EXR, camera files, lists, COLMAP, BlocksExchange): the floor below every reader
and writer of whugen's files. A codec takes arrays, or a type of this package (a layer constant over each
face is a :class:`.facelayer.FaceLayer`); it imports nothing of scene/, render/, dataset/, steps/ or cli/
(docs/architecture.md, held by tests/test_house.py)."""
