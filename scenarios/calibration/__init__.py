"""The ``calibration`` scenario: a camera extrinsic corrected by touching cubes (RGB-D/proximity thesis, §4.1)."""
