"""How far apart two runs of the same float32 computation may be when their sums are ordered
differently: the tolerances for comparing a stream across batch compositions.

A stream stepped alone and the same stream stepped in a batch (of 2 when the warm pool warms
streams, of 8 beside other sessions, with CFG rows added) is the same arithmetic, but CPU
kernels choose their blocking and vector width by batch size, thread count and instruction
set, so each convolution's sum over its C * k terms (about 100 to 400 here) is added in
another order. Each order is a few ulps from the exact value, and float32 eps is 1.2e-7.
Where the batch composition is the same (a snapshot restored, a traced against an eager
network on the same batch, a history replayed) the comparisons stay bit-for-bit: those are
contracts, and none of these tolerances belongs there.

The bounds, with the largest differences measured on this project's AVX2-only CPU (streams of
200 seeds, 1 and 2 threads, and ATEN_CPU_CAPABILITY=default against avx2):

- ONE_PASS, one network pass of O(1) outputs: a few ulps in each of about a dozen layers,
  12 * 4 * 1.2e-7 ~ 6e-6, so atol = rtol = 1e-5. Measured: 1.6e-6.
- STREAM_FEATURES, the features a sampler emits (O(1) normalised; the rtol covers raw ones,
  a root height of 90 cm): a frame has been through K = 16 passes, one per noise level, each
  pass's difference carried by the buffer into the next, 16 * 6e-6 ~ 1e-4, so
  atol = rtol = 1e-4. Measured: 1.9e-6.
- STREAM_ROTATIONS, the rotations decoded from them (quaternions a server sends, matrices of
  a Motion: entries at most 1, so no rtol): decoding normalises each 6D rotation's columns
  (Gram-Schmidt), dividing a difference by the column's length, as short as 0.1 in an
  untrained tiny model (a gain of 10.4 measured), so atol = 1e-3. Measured: 1.8e-5, and
  2.5e-5 in a run that failed at the old 1e-5. Streams of two different seeds differ by more
  than 1.7, a thousand times that.
"""

from __future__ import annotations

from typing import Final

ONE_PASS: Final = {"atol": 1e-5, "rtol": 1e-5}
STREAM_FEATURES: Final = {"atol": 1e-4, "rtol": 1e-4}
STREAM_ROTATIONS: Final = {"atol": 1e-3, "rtol": 0.0}
