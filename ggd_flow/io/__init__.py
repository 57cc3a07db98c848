"""Dataset readers and writers: parse raw sequences (TUM/Bonn/Wild-SLAM layouts, image folders,
videos, DAVIS) into frames, timestamps, cameras and ground truth (``sources``), write them as the
pipeline's frame artifacts (``ingest``), and read and write pose tables in either format (``poses``).
No engine knowledge here; the ``ingest`` stage (``stages/ingest.py``) passes these functions the
catalog's paths."""
