"""Seat motion restitution (issue 7): bust dynamics (eq. 38–39), seat cueing on the classical washout, node, CLI."""
