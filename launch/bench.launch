<launch>
  <!-- bench_depth_nodelet: nodelet path vs bare DepthModel forward over a bag's frames. -->
  <arg name="bag"/>
  <arg name="model" default="untrained:640x192"/>
  <arg name="frames" default="30"/>
  <arg name="threads" default="0"/>
  <env name="OMP_WAIT_POLICY" value="PASSIVE"/>  <!-- as launch/depth.launch -->
  <node pkg="rcvc_depth" type="bench_depth_nodelet" name="bench_depth_nodelet" output="screen"
        required="true"
        args="--bag $(arg bag) --model $(arg model) --frames $(arg frames) --threads $(arg threads)"/>
</launch>
