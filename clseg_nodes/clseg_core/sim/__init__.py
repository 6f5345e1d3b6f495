"""Synthetic data: procedural rooms with exact NYU40 labels (synth, synth_random), the bundled sample
and the pre-training bank."""
