"""Developer tools run from the repository root (not installed): training views and the CNN verifier's
training, the behaviour invariant of the lockstep landings."""
