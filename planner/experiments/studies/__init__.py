"""One module per study of the paper's section 4; each exposes ``STUDY``."""
