"""Shared kernel of QLACS fleet: mine map, wire protocol, key space, bus settings, hazard rules.

Every component imports this package; it imports none of them.
"""
