<launch>
  <!-- Plays a camera bag (rcvc_synth's, or a real car's) into launch/depth.launch on the
       bag's clock. With record_dir set, depth_recorder writes depth PNGs, one PCD and a
       summary there and the launch ends when the bag has been processed. -->
  <arg name="bag"/>
  <arg name="rate" default="1.0"/>
  <arg name="delay" default="3.0"/>               <!-- seconds before playback starts -->
  <arg name="model" default="$(find rcvc_depth)/models/default_metric.rcvc"/>  <!-- metres; models/default.rcvc: relative, use scale_mode camera_height -->
  <arg name="camera" default="camera"/>
  <arg name="scale_mode" default="none"/>
  <arg name="output_size" default="model"/>
  <arg name="num_threads" default="0"/>
  <arg name="rviz" default="false"/>
  <arg name="rviz_config" default="$(find rcvc_depth)/rviz/depth.rviz"/>
  <arg name="standalone" default="false"/>         <!-- depth_node instead of a manager -->
  <arg name="record_dir" default=""/>
  <arg name="groundtruth_dir" default=""/>        <!-- KITTI depth PNGs of the bag's frames -->
  <arg name="model_note" default=""/>

  <param name="/use_sim_time" value="true"/>

  <include file="$(find rcvc_depth)/launch/depth.launch">
    <arg name="camera" value="$(arg camera)"/>
    <arg name="model" value="$(arg model)"/>
    <arg name="scale_mode" value="$(arg scale_mode)"/>
    <arg name="output_size" value="$(arg output_size)"/>
    <arg name="num_threads" value="$(arg num_threads)"/>
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="rviz_config" value="$(arg rviz_config)"/>
    <arg name="standalone" value="$(arg standalone)"/>
  </include>

  <node pkg="rosbag" type="play" name="play" output="screen"
        args="--clock -q -d $(arg delay) -r $(arg rate) $(arg bag)"/>

  <group if="$(eval record_dir != '')" ns="$(arg camera)">
    <node pkg="rcvc_depth" type="depth_recorder" name="depth_recorder" output="screen"
          required="true">
      <param name="out_dir" value="$(arg record_dir)"/>
      <param name="groundtruth_dir" value="$(arg groundtruth_dir)"/>
      <param name="model_note" value="$(arg model_note)"/>
      <param name="idle_timeout" value="8.0"/>
      <remap from="image" to="image_raw"/>
    </node>
  </group>
</launch>
