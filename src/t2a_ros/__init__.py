"""ROS 2 (Jazzy) nodes of the Text2Action-on-Baxter suite: thin message conversion around t2a_model and baxter_sim."""
