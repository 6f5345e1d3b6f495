"""Synthetic data: procedural rooms with exact NYU40 labels (styles, synth_random; room, builder_base,
furniture, wall_items, room_builder, clearance; render, trajectory; synth: scenes of frames), the
bundled sample and the pre-training bank."""
