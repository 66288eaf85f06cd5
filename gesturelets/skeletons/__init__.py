"""What every layer shares: the named joint sets (``joints``) and the skeleton-sequence file
(``sequence_file``). Pulls in numpy only, so the pose side and the gesture side can both import it."""
