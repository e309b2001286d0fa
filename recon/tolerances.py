"""Named tolerances and targets of the reconstruction modules, in one place."""
