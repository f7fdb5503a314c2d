"""Running a fleet: the compose file as the one description (:mod:`.compose`), the launcher
that runs it as local processes (:mod:`.launcher`), make-before-break hot swap
(:mod:`.swap`) and looking at a running fleet from outside (:mod:`.observe`)."""
