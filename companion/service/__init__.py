"""The companion as a long-running service: ``companion run`` (``runner``), its pure core (``core``),
the control protocol of the mission CLI (``protocol``), the status it reports (``status``) and the
per-flight logs it writes (``flightlog``). Sockets live in ``companion.link`` (control socket, sd_notify)."""
