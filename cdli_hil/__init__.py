"""cdli-hil: the controller of a cable-driven locomotion interface.

The controller meets the (simulated or real) prototype only through the CAN
frames of ``config/cdli.dbc``; it imports nothing from ``firmware_sim``.
"""
