"""Landing reports and paper-style figures, shared by ``sitl fly`` (SITL truth) and ``companion report``
(a flight's own .tlog + .jsonl). Pure: no sitl imports, no sockets."""
