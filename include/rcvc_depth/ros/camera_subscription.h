// Camera subscription with the transport a user names (~image_transport: raw, compressed,
// theora, ...), as image_pipeline's nodelets take it. A transport whose plugin is not
// installed (Debian ships only raw) makes image_transport throw TransportLoadException from
// subscribeCamera, which inside a connection callback would abort the whole nodelet
// manager; here it becomes a named error and the subscription falls back to raw.
#pragma once

#include <image_transport/image_transport.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>

#include <string>

namespace rcvc_depth {

// `note` (may be null) receives the error when the named transport could not be loaded,
// and is cleared otherwise.
template <class T>
image_transport::CameraSubscriber subscribe_camera(
    image_transport::ImageTransport& it, const std::string& topic, uint32_t queue_size,
    void (T::*callback)(const sensor_msgs::ImageConstPtr&, const sensor_msgs::CameraInfoConstPtr&),
    T* object, const ros::NodeHandle& private_nh, std::string* note) {
  const image_transport::TransportHints hints("raw", ros::TransportHints(), private_nh);
  try {
    image_transport::CameraSubscriber sub =
        it.subscribeCamera(topic, queue_size, callback, object, hints);
    if (note) note->clear();
    return sub;
  } catch (const image_transport::TransportLoadException& e) {
    std::string loadable;
    for (const std::string& name : it.getLoadableTransports())
      loadable += (loadable.empty() ? "" : ", ") + name;
    const std::string msg = "image_transport '" + hints.getTransport() + "' cannot be loaded (" +
                            e.what() + "); subscribed with 'raw' (loadable: " + loadable + ")";
    ROS_ERROR_STREAM(private_nh.getNamespace() << ": " << msg);
    if (note) *note = msg;
    // TransportHints reads ~image_transport again unless pointed at a namespace without it.
    const image_transport::TransportHints raw("raw", ros::TransportHints(),
                                              ros::NodeHandle(private_nh, "raw_fallback"));
    return it.subscribeCamera(topic, queue_size, callback, object, raw);
  }
}

}  // namespace rcvc_depth
