<launch>
  <!-- Depth + online adaptation in one nodelet manager: rcvc_depth/DepthNodelet and
       rcvc_depth/AdaptationNodelet on the same camera. With fine_tune the adaptation
       nodelet hands its accepted weights to the depth nodelet (a pointer swap in the
       shared process, ~model_key).
       In:  /$(arg camera)/$(arg image) + /$(arg camera)/camera_info (+ TF odom -> camera
            with use_tf_poses)
       Out: depth/* as launch/depth.launch, adaptation/consistency (rcvc_depth/Consistency),
            adaptation/error_image; service rcvc_adaptation/save_checkpoint. -->
  <arg name="camera" default="camera"/>
  <arg name="image" default="image_raw"/>
  <arg name="model" default="$(find rcvc_depth)/models/default_metric.rcvc"/>  <!-- metres; models/default.rcvc: relative, use scale_mode camera_height -->
  <arg name="depth_config" default="$(find rcvc_depth)/config/depth.yaml"/>
  <arg name="scale_mode" default="none"/>          <!-- depth nodelet: none | fixed | camera_height -->
  <arg name="image_transport" default="raw"/>
  <arg name="device" default="cpu"/>               <!-- both nodelets: cpu | cuda | cuda:N -->
  <arg name="config" default="$(find rcvc_depth)/config/adaptation.yaml"/>
  <arg name="fine_tune" default="false"/>
  <arg name="use_tf_poses" default="false"/>
  <arg name="checkpoint_dir" default=""/>
  <arg name="checkpoint_every" default="0"/>     <!-- kept steps between checkpoints -->
  <arg name="depth_threads" default="1"/>
  <arg name="adaptation_threads" default="1"/>
  <arg name="manager" default="depth_manager"/>

  <env name="OMP_WAIT_POLICY" value="PASSIVE"/>  <!-- see launch/depth.launch -->

  <group ns="$(arg camera)">
    <node pkg="nodelet" type="nodelet" name="$(arg manager)" args="manager" output="screen">
      <env name="MALLOC_MMAP_THRESHOLD_" value="1073741824"/>
      <env name="MALLOC_TRIM_THRESHOLD_" value="1073741824"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="rcvc_depth"
          args="load rcvc_depth/DepthNodelet $(arg manager)" output="screen" required="true">
      <rosparam command="load" file="$(arg depth_config)"/>
      <param name="model" value="$(arg model)"/>
      <param name="num_threads" value="$(arg depth_threads)"/>
      <param name="model_key" value="$(arg manager)/depth"/>
      <param name="scale_mode" value="$(arg scale_mode)"/>
      <param name="image_transport" value="$(arg image_transport)"/>
      <param name="device" value="$(arg device)"/>
      <remap from="image" to="$(arg image)"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="rcvc_adaptation"
          args="load rcvc_depth/AdaptationNodelet $(arg manager)" output="screen" required="true">
      <rosparam command="load" file="$(arg config)"/>
      <param name="model" value="$(arg model)"/>
      <param name="num_threads" value="$(arg adaptation_threads)"/>
      <param name="model_key" value="$(arg manager)/depth"/>
      <param name="image_transport" value="$(arg image_transport)"/>
      <param name="device" value="$(arg device)"/>
      <param name="fine_tune" value="$(arg fine_tune)"/>
      <param name="use_tf_poses" value="$(arg use_tf_poses)"/>
      <param name="checkpoint_dir" value="$(arg checkpoint_dir)"/>
      <param name="checkpoint_every" value="$(arg checkpoint_every)"/>
      <remap from="image" to="$(arg image)"/>
    </node>
  </group>
</launch>
