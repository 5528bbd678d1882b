"""Composition: the `qlacs` command, the launcher of a whole mission, the rendezvous router and
the status monitor. The only package that imports the components."""
