"""The depth-ranging instrument: two single-pixel transparent detectors behind a lens (model and inversion)."""
