"""Motion data: BVH files, skeletons, rotations, the paper's per-frame features, training windows.

The first stage of the data path (docs/architecture.md): a BVH file becomes a Motion, a Motion
becomes features through a FeatureLayout, a folder of them becomes a Corpus of windows.
"""
