"""The room generator's version, part of every generated bag's stamp (the sample's VERSION, the bank's
BANK, the report and adaptation sets' GENERATOR): bump it when a change to the room builder, the
trajectory or the renderer changes what a (style, seed) renders, so that every bag made before is
rebuilt rather than silently mixed with new ones.

1: up to 2026-12.  2: the trajectory's start no longer depends on the CPU (numpy's default sort
ordered the clearance grid's ties by the SIMD kernel it dispatched to: AVX-512, AVX2, none, NEON).
"""
GENERATOR_VERSION = 2
