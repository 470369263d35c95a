# a2s-ingest: copy captures into a workspace (a2s_slam.capture.ingest.IngestConfig).
fps: 10.0          # working rate in frames/s, as the reference system uses; 0 keeps every source frame
commit_every: 25   # frames per catalog transaction: at most this many are redone after a kill
