"""pyserial URL handlers of the lockstep run (see :mod:`oboat.memports`).

:func:`oboat.memports.install` puts this package first in
``serial.protocol_handler_packages``; pyserial then takes ``socket://`` URLs
from :mod:`oboat.serialmem.protocol_socket` instead of its own TCP handler.
"""
