<library path="lib/librcvc_depth_nodelet">
  <class name="rcvc_depth/DepthNodelet" type="rcvc_depth::ros_layer::DepthNodelet"
         base_class_type="nodelet::Nodelet">
    <description>
      Monocular depth: image + camera_info in; depth/image (32FC1 metres, REP 118),
      depth/camera_info, depth/image_color (bgr8) and depth/points (PointCloud2) out.
    </description>
  </class>
  <class name="rcvc_depth/AdaptationNodelet" type="rcvc_depth::ros_layer::AdaptationNodelet"
         base_class_type="nodelet::Nodelet">
    <description>
      Online adaptation: image + camera_info in; adaptation/consistency (the DFA / VDA
      objective on every window t-1, t, t+1) and adaptation/error_image out; optional
      guarded fine-tuning whose weights go to the DepthNodelet of the same manager.
    </description>
  </class>
</library>
