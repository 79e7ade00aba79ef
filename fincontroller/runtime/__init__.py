"""The real-time runtime: loop, modes, supervision, service, operator socket."""
