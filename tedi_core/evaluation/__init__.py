"""Evaluation: metrics of generated motion against real data, baselines, and the report.

    metrics.py    speed, jerk, window variance, foot skate of one motion
    render.py     filmstrips: a motion drawn as stick figures, to look at what a model makes
    bodyparts.py  which joint is a hand, a knee, ... found by name and hierarchy
    features.py   per-window kinetic and geometric feature vectors
    scores.py     FID, diversity, divergence, jerk at transitions, collapse curves, skating
    outpaint.py   the fixed-window diffusion baseline made long by outpainting
    classifier.py an action and style classifier of 2-s windows trained on the real data: how
                  often generated motion shows the requested labels, how soon after a switch
    output.py     a benchmark's report as JSON, printed and written
    report.py     `tedi-eval report`: generate every method, score it, write docs/evaluation.md
    markdown.py   docs/evaluation.md from the report's figures; plots.py its plots

What the scripts in bench/ compute:
    streams.py    many labelled streams of a model stepped as one batch, decoded as sent
    realdata.py   the real clips' reference speeds and jerk, per action and style
    labelruns.py  long labelled streams, styles and guidance read by the classifier
    switching.py  label switches over every ordered pair of actions, and how soon they agree
    smoothing.py  what an output smoothing kernel takes from real and generated motion
    stability.py  per-minute speed and variance of long streams against real motion
    following.py  how closely a stream follows a guide clip or a trajectory

Definitions of every metric: docs/evaluation.md.
"""
