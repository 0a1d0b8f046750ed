"""Pictures of runs: replays of flight logs through MuJoCo's offscreen renderer, and videos."""
