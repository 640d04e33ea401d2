"""What a run recording's writers (the vehicle service's recorder, the simulator's truth) and its reader
(`vtrack review`) share: timeline, application id, entity layouts, the viewer's blueprint, record types."""
