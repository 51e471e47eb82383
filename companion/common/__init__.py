"""What the companion and the SITL share, and nothing else of the companion: frames and their conversions,
the clock, config validation, the MAVLink wire fast path, STATUSTEXT's chunking and signing-key files, the
camera frame strip, the landing marker's description, the trace row, the terminal progress line.

Every module here imports only the standard library, numpy, cv2, pymavlink and other ``companion.common``
modules (``tests/test_import_boundaries.py`` checks it), so the SITL can use them without loading any of the
companion's guidance.
"""
