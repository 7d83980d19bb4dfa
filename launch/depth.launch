<launch>
  <!-- Monocular depth: a nodelet manager with rcvc_depth/DepthNodelet in it.
       In:  /$(arg camera)/$(arg image) + /$(arg camera)/camera_info
       Out: /$(arg camera)/depth/image (32FC1 m), depth/camera_info, depth/image_color,
            depth/points (PointCloud2); metres only: a relative model's depth reaches them
            once scale_mode gives it a scale. publish_relative:=true adds
            depth_relative/image + camera_info (the model's own units). -->
  <arg name="camera" default="camera"/>            <!-- camera namespace -->
  <arg name="image" default="image_raw"/>          <!-- image topic in that namespace -->
  <arg name="model" default="$(find rcvc_depth)/models/default_metric.rcvc"/>  <!-- metres; models/default.rcvc: relative, use scale_mode camera_height -->
  <arg name="config" default="$(find rcvc_depth)/config/depth.yaml"/>
  <arg name="scale_mode" default="none"/>          <!-- none | fixed | camera_height -->
  <arg name="output_size" default="model"/>        <!-- model | input -->
  <arg name="camera_height" default="1.65"/>       <!-- m, scale_mode camera_height -->
  <arg name="publish_relative" default="false"/>   <!-- also depth_relative/image -->
  <arg name="image_transport" default="raw"/>      <!-- raw, compressed, ... if installed -->
  <arg name="target_frame" default=""/>            <!-- "": depth/points in the camera frame -->
  <arg name="device" default="cpu"/>               <!-- cpu | cuda | cuda:N -->
  <arg name="num_threads" default="0"/>            <!-- LibTorch threads, 0 = all cores -->
  <arg name="manager" default="depth_manager"/>
  <arg name="start_manager" default="true"/>       <!-- false: load into an existing one -->
  <!-- true: one depth_node process (the same nodelet through nodelet::Loader) instead of
       manager + nodelet; needs no nodelet binary (Debian: libnodeletlib-tools). -->
  <arg name="standalone" default="false"/>
  <arg name="rviz" default="false"/>
  <arg name="rviz_config" default="$(find rcvc_depth)/rviz/depth.rviz"/>

  <!-- LibTorch's OpenMP threads spin at every barrier by default; when the cores are
       shared with other work (any ROS graph) that makes inference several times slower
       (docs/speed.md). -->
  <env name="OMP_WAIT_POLICY" value="PASSIVE"/>

  <group ns="$(arg camera)" unless="$(arg standalone)">
    <!-- glibc handing big buffers back to the OS after every frame slows LibTorch down;
         a nodelet cannot change its manager's allocator, the launch file can (the same
         settings as mallopt in depth_node). -->
    <node if="$(arg start_manager)" pkg="nodelet" type="nodelet" name="$(arg manager)"
          args="manager" output="screen">
      <env name="MALLOC_MMAP_THRESHOLD_" value="1073741824"/>
      <env name="MALLOC_TRIM_THRESHOLD_" value="1073741824"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="rcvc_depth"
          args="load rcvc_depth/DepthNodelet $(arg manager)" output="screen" required="true">
      <rosparam command="load" file="$(arg config)"/>
      <param name="model" value="$(arg model)"/>
      <param name="scale_mode" value="$(arg scale_mode)"/>
      <param name="output_size" value="$(arg output_size)"/>
      <param name="num_threads" value="$(arg num_threads)"/>
      <param name="camera_height" value="$(arg camera_height)"/>
      <param name="publish_relative" value="$(arg publish_relative)"/>
      <param name="image_transport" value="$(arg image_transport)"/>
      <param name="target_frame" value="$(arg target_frame)"/>
      <param name="device" value="$(arg device)"/>
      <remap from="image" to="$(arg image)"/>
    </node>
  </group>

  <group ns="$(arg camera)" if="$(arg standalone)">
    <node pkg="rcvc_depth" type="depth_node" name="rcvc_depth" output="screen" required="true">
      <rosparam command="load" file="$(arg config)"/>
      <param name="model" value="$(arg model)"/>
      <param name="scale_mode" value="$(arg scale_mode)"/>
      <param name="output_size" value="$(arg output_size)"/>
      <param name="num_threads" value="$(arg num_threads)"/>
      <param name="camera_height" value="$(arg camera_height)"/>
      <param name="publish_relative" value="$(arg publish_relative)"/>
      <param name="image_transport" value="$(arg image_transport)"/>
      <param name="target_frame" value="$(arg target_frame)"/>
      <param name="device" value="$(arg device)"/>
      <remap from="image" to="$(arg image)"/>
    </node>
  </group>

  <!-- In the camera's namespace: the config's topics are relative (depth/points, ...). -->
  <node if="$(arg rviz)" ns="$(arg camera)" pkg="rviz" type="rviz" name="rviz" output="screen"
        args="-d $(arg rviz_config)"/>
</launch>
