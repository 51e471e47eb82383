"""MAVLink link of the companion: the only place on this side that imports pymavlink or socket."""
