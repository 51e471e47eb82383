"""Lockstep runner, ``sitl fly``, landing reports and plots."""
