"""What every layer of clseg_core shares: repository paths, the NYU40 label set, rigid transforms,
image decoding, the SensorFrame type, metrics, run events, the allocator and torch-device settings."""
