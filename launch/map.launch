<launch>
  <!-- map_node: the depth nodelet's depth/points fused into an OctoMap by TF, beside
       launch/depth.launch or launch/play_bag.launch (docs/mapping.md). The occupied voxels
       are on ~occupied (visualization_msgs/MarkerArray: add a MarkerArray display in rviz,
       fixed frame map_frame); `rosservice call /rcvc_map/save_map` writes save_path (.bt),
       and so does shutdown. -->
  <arg name="camera" default="camera"/>
  <arg name="map_frame" default="odom"/>
  <arg name="resolution" default="0.2"/>
  <arg name="max_range" default="20.0"/>        <!-- metres: farther rays free up to here -->
  <arg name="publish_every" default="5"/>       <!-- clouds between MarkerArray updates -->
  <arg name="save_path" default=""/>            <!-- e.g. $(env HOME)/map.bt -->

  <node pkg="rcvc_depth" type="map_node" name="rcvc_map" output="screen">
    <remap from="points" to="/$(arg camera)/depth/points"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="resolution" value="$(arg resolution)"/>
    <param name="max_range" value="$(arg max_range)"/>
    <param name="publish_every" value="$(arg publish_every)"/>
    <param name="save_path" value="$(arg save_path)"/>
  </node>
</launch>
