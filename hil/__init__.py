"""hil: hardware-in-the-loop harness (CAN bus of eight CiA 402 drives around the controller FMU).

The harness is built on top of the controller FMU (fmu_src/) and the plant of pcwmodel; its bus, drive and
bench modules arrive with that work. The package exists now so that the layout and the distribution name it.
"""
