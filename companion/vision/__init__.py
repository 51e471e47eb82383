"""Vision layer: the landing marker, two-stage detection with CNN verification, relative geometry."""
