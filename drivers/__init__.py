"""teapluck.drivers: the finger, camera and positioner behind small interfaces.

Each kind has one abstract base and real and fake implementations that behave
alike: :mod:`.finger` (interface and commands), :mod:`.sim` (in-process
simulated rig over :mod:`.physics`), :mod:`.camera` and :mod:`.scenes`
(cameras), :mod:`.positioner`.
"""
