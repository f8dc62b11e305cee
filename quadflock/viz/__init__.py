"""Views of a run: the Rerun dashboard, fed live by the sim-host process or from a log by
``quadflock replay``. Imports ``common`` only; ``ops`` wires it to either."""
