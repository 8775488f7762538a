"""Rig bring-up: the commands a new user of the hardware runs before the first
pluck (``teapluck-rig``): force-sensor calibration with reference weights,
motor jog and direction check, camera-to-positioner calibration, and a
hardware self-test. Library code here never prints or prompts; the command
line (:mod:`.cli`) supplies the prompts and the output."""
