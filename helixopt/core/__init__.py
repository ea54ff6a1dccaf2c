"""The foundation every other folder stands on: exceptions, units, argument checks, card reading.

``core`` imports nothing from helixopt outside itself.
"""
