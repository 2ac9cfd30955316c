"""Reading and writing what manipgraph consumes and produces (recordings, logs), below every estimator layer."""
