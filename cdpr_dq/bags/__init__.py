"""rosbag2 bags: the reader, CDR, the MCAP writer, the replay and the topics it writes."""
