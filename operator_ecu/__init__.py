"""The operator ECU: R. Filla's event-driven operator model of a wheel loader operator,
a finite state machine over the phases of the short loading cycle."""
