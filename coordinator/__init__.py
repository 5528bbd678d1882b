"""Coordinator: ACS route planning, route assignment, liveliness watch, re-planning, report."""
