"""pyserial URL handlers (``protocol_<scheme>.py``), found through
``serial.protocol_handler_packages``: ``grblsim://`` is a simulated GRBL 1.1 controller."""
