"""Evaluation: metrics of generated motion against real data, baselines, and the report.

    bodyparts.py  which joint is a hand, a knee, ... found by name and hierarchy
    features.py   per-window kinetic and geometric feature vectors
    scores.py     FID, diversity, divergence, jerk at transitions, collapse curves, skating
    outpaint.py   the fixed-window diffusion baseline made long by outpainting
    classifier.py an action and style classifier of 2-s windows trained on the real data: how
                  often generated motion shows the requested labels, how soon after a switch
    output.py     a benchmark's report as JSON, printed and written
    report.py     `tedi-eval report`: generate every method, score it, write docs/evaluation.md

Definitions of every metric: docs/evaluation.md.
"""
