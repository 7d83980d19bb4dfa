#include "rcvc_depth/core/synth/renderer.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "rcvc_depth/core/synth/noise.h"

namespace rcvc_depth {
namespace core {
namespace synth {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kEps = 1e-6;
constexpr int kNoHit = -100;
// Ground kinds stored in the hit buffer (primitives use indices >= 0).
constexpr int kRoad = -1, kSidewalk = -2, kCurb = -3;

inline double fract(double x) { return x - std::floor(x); }
inline float smoothstep(float a, float b, float x) {
  const float t = std::clamp((x - a) / (b - a), 0.0f, 1.0f);
  return t * t * (3 - 2 * t);
}

// Ray (o + t d) against an oriented box; returns t of entry and the entry face
// (2 * axis + (0: negative side, 1: positive side)).
double hit_box(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
               int8_t* face) {
  const double c = std::cos(p.yaw), s = std::sin(p.yaw);
  const Eigen::Vector3d r = o - p.centre;
  const double ol[3] = {c * r.x() + s * r.y(), -s * r.x() + c * r.y(), r.z()};
  const double dl[3] = {c * d.x() + s * d.y(), -s * d.x() + c * d.y(), d.z()};
  double tn = -kInf, tf = kInf;
  int8_t f = -1;
  for (int a = 0; a < 3; ++a) {
    const double h = p.half[a];
    if (std::abs(dl[a]) < 1e-12) {
      if (std::abs(ol[a]) > h) return kInf;
      continue;
    }
    double t1 = (-h - ol[a]) / dl[a], t2 = (h - ol[a]) / dl[a];
    int8_t fa = static_cast<int8_t>(2 * a);
    if (t1 > t2) {
      std::swap(t1, t2);
      fa = static_cast<int8_t>(2 * a + 1);
    }
    if (t1 > tn) {
      tn = t1;
      f = fa;
    }
    tf = std::min(tf, t2);
    if (tn > tf) return kInf;
  }
  if (tn <= kEps) return kInf;  // camera inside or box behind
  *face = f;
  return tn;
}

double hit_cylinder(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const double ox = o.x() - p.centre.x(), oy = o.y() - p.centre.y();
  const double a = d.x() * d.x() + d.y() * d.y();
  if (a < 1e-18) return kInf;
  const double b = ox * d.x() + oy * d.y();
  const double c = ox * ox + oy * oy - p.half.x() * p.half.x();
  const double disc = b * b - a * c;
  if (disc < 0) return kInf;
  const double t = (-b - std::sqrt(disc)) / a;
  if (t <= kEps) return kInf;
  const double z = o.z() + t * d.z();
  return std::abs(z - p.centre.z()) <= p.half.z() ? t : kInf;
}

double hit_sphere(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const Eigen::Vector3d r = o - p.centre;
  const double a = d.squaredNorm(), b = r.dot(d), c = r.squaredNorm() - p.half.x() * p.half.x();
  const double disc = b * b - a * c;
  if (disc < 0) return kInf;
  const double t = (-b - std::sqrt(disc)) / a;
  return t > kEps ? t : kInf;
}

// Conservative image rectangle of a primitive; false when it cannot be seen.
bool screen_rect(const Primitive& p, const Eigen::Isometry3d& T_cam_world, const PinholeIntrinsics& cam,
                 int* x0, int* y0, int* x1, int* y1) {
  Eigen::Vector3d half = p.half;
  if (p.shape != Shape::kBox)
    half = Eigen::Vector3d(p.half.x(), p.half.x(),
                           p.shape == Shape::kSphere ? p.half.x() : p.half.z());
  const double c = std::cos(p.yaw), s = std::sin(p.yaw);
  double umin = kInf, umax = -kInf, vmin = kInf, vmax = -kInf;
  bool behind = false;
  int in_front = 0;
  for (int k = 0; k < 8; ++k) {
    const double lx = (k & 1 ? 1 : -1) * half.x(), ly = (k & 2 ? 1 : -1) * half.y();
    const double lz = (k & 4 ? 1 : -1) * half.z();
    const Eigen::Vector3d w = p.shape == Shape::kBox
                                  ? p.centre + Eigen::Vector3d(c * lx - s * ly, s * lx + c * ly, lz)
                                  : p.centre + Eigen::Vector3d(lx, ly, lz);
    const Eigen::Vector3d q = T_cam_world * w;
    if (q.z() < 0.05) {
      behind = true;
      continue;
    }
    ++in_front;
    const double u = cam.fx * q.x() / q.z() + cam.cx, v = cam.fy * q.y() / q.z() + cam.cy;
    umin = std::min(umin, u);
    umax = std::max(umax, u);
    vmin = std::min(vmin, v);
    vmax = std::max(vmax, v);
  }
  if (in_front == 0) return false;
  if (behind) {  // straddles the camera plane: test the whole image
    umin = vmin = -kInf;
    umax = vmax = kInf;
  }
  *x0 = static_cast<int>(std::max(0.0, std::floor(umin) - 1));
  *y0 = static_cast<int>(std::max(0.0, std::floor(vmin) - 1));
  *x1 = static_cast<int>(std::min(double(cam.width - 1), std::ceil(umax) + 1));
  *y1 = static_cast<int>(std::min(double(cam.height - 1), std::ceil(vmax) + 1));
  return *x0 <= *x1 && *y0 <= *y1;
}

Eigen::Vector3f sky(const Eigen::Vector3d& dir) {
  const double elev = dir.z() / dir.norm();
  const float t = static_cast<float>(std::clamp(elev * 3.0, 0.0, 1.0));
  const Eigen::Vector3f horizon(0.78f, 0.84f, 0.9f), zenith(0.36f, 0.55f, 0.85f);
  return horizon + t * (zenith - horizon);
}

// Bounding circle (ground plane) and top of a primitive.
void footprint_of(const Primitive& p, Eigen::Vector2d* c, double* r, double* top) {
  *c = p.centre.head<2>();
  *r = p.shape == Shape::kBox ? std::hypot(p.half.x(), p.half.y()) : p.half.x();
  *top = p.centre.z() + (p.shape == Shape::kSphere ? p.half.x() : p.half.z());
}

// Ray against any primitive; `face` gets a box's entry face (left as it is otherwise).
double hit_any(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
               int8_t* face) {
  switch (p.shape) {
    case Shape::kBox:
      return hit_box(p, o, d, face);
    case Shape::kCylinder:
      return hit_cylinder(p, o, d);
    default:
      return hit_sphere(p, o, d);
  }
}

}  // namespace

void ShadowGrid::build(const std::vector<Primitive>& prims) {
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(kInf), hi = -lo;
  top_ = 0.0;
  for (const Primitive& p : prims) {
    Eigen::Vector2d c;
    double r, top;
    footprint_of(p, &c, &r, &top);
    lo = lo.cwiseMin(c - Eigen::Vector2d::Constant(r));
    hi = hi.cwiseMax(c + Eigen::Vector2d::Constant(r));
    top_ = std::max(top_, top);
  }
  if (prims.empty()) lo = hi = Eigen::Vector2d::Zero();
  origin_ = lo;
  nx_ = static_cast<int>(std::floor((hi.x() - lo.x()) / kCell)) + 1;
  ny_ = static_cast<int>(std::floor((hi.y() - lo.y()) / kCell)) + 1;
  // Two passes: count per cell, then fill (a flat CSR layout).
  std::vector<int> count(size_t(nx_) * ny_ + 1, 0);
  for (int pass = 0; pass < 2; ++pass) {
    for (size_t i = 0; i < prims.size(); ++i) {
      Eigen::Vector2d c;
      double r, top;
      footprint_of(prims[i], &c, &r, &top);
      const int x0 = std::max(0, int(std::floor((c.x() - r - lo.x()) / kCell)));
      const int x1 = std::min(nx_ - 1, int(std::floor((c.x() + r - lo.x()) / kCell)));
      const int y0 = std::max(0, int(std::floor((c.y() - r - lo.y()) / kCell)));
      const int y1 = std::min(ny_ - 1, int(std::floor((c.y() + r - lo.y()) / kCell)));
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) {
          const size_t k = size_t(y) * nx_ + x;
          if (pass == 0) ++count[k + 1];
          else items_[start_[k] + count[k]++] = static_cast<int>(i);
        }
      }
    }
    if (pass == 0) {
      start_.assign(count.size(), 0);
      for (size_t k = 1; k < count.size(); ++k) start_[k] = start_[k - 1] + count[k];
      items_.assign(start_.back(), 0);
      std::fill(count.begin(), count.end(), 0);
    }
  }
  stamp_.assign(prims.size(), 0);
  query_ = 0;
}

bool ShadowGrid::occluded(const std::vector<Primitive>& prims, const Eigen::Vector3d& point,
                          const Eigen::Vector3d& sun) {
  if (sun.z() <= 1e-6 || point.z() >= top_ || nx_ <= 0) return false;
  if (++query_ == 0) {  // wrapped: forget every stamp
    std::fill(stamp_.begin(), stamp_.end(), 0);
    query_ = 1;
  }
  // Along the ray's ground track, from the point until the ray is above every solid.
  const double t_end = (top_ - point.z()) / sun.z();
  const double gx = (point.x() - origin_.x()) / kCell, gy = (point.y() - origin_.y()) / kCell;
  int x = static_cast<int>(std::floor(gx)), y = static_cast<int>(std::floor(gy));
  const int sx = sun.x() > 0 ? 1 : -1, sy = sun.y() > 0 ? 1 : -1;
  const double dx = std::abs(sun.x()) > 1e-12 ? kCell / std::abs(sun.x()) : kInf;
  const double dy = std::abs(sun.y()) > 1e-12 ? kCell / std::abs(sun.y()) : kInf;
  double tx = std::abs(sun.x()) > 1e-12 ? ((sx > 0 ? x + 1 : x) - gx) * kCell / sun.x() : kInf;
  double ty = std::abs(sun.y()) > 1e-12 ? ((sy > 0 ? y + 1 : y) - gy) * kCell / sun.y() : kInf;
  for (double t = 0.0; t <= t_end;) {
    if (x >= 0 && y >= 0 && x < nx_ && y < ny_) {
      const size_t k = size_t(y) * nx_ + x;
      for (int j = start_[k]; j < start_[k + 1]; ++j) {
        const int i = items_[j];
        if (stamp_[i] == query_) continue;
        stamp_[i] = query_;
        int8_t face = 0;
        if (hit_any(prims[i], point, sun, &face) < kInf) return true;
      }
    } else if ((x < 0 && sx < 0) || (y < 0 && sy < 0) || (x >= nx_ && sx > 0) ||
               (y >= ny_ && sy > 0)) {
      return false;  // left the grid for good
    }
    if (tx < ty) {
      t = tx;
      tx += dx;
      x += sx;
    } else {
      t = ty;
      ty += dy;
      y += sy;
    }
  }
  return false;
}

Renderer::Renderer(const PinholeIntrinsics& camera) : camera_(camera) {
  const size_t n = size_t(camera.width) * camera.height;
  dirs_.resize(n);
  t_.resize(n);
  hit_.resize(n);
  face_.resize(n);
}

void Renderer::render(const Scene& scene, const Eigen::Isometry3d& T_world_cam, double time,
                      double exposure, RenderedFrame* out) {
  const int W = camera_.width, H = camera_.height;
  const Eigen::Matrix3d R = T_world_cam.rotation();
  const Eigen::Vector3d o = T_world_cam.translation();
  const Eigen::Isometry3d T_cam_world = T_world_cam.inverse();
  const RoadLayout& road = scene.road;
  const double hw = road.half_width();
  const bool has_road = !scene.path.empty();

  // Rays with camera-frame z = 1, so t is the depth along the optical axis.
  for (int v = 0; v < H; ++v) {
    for (int u = 0; u < W; ++u) {
      const size_t k = size_t(v) * W + u;
      dirs_[k] =
          R * Eigen::Vector3d((u - camera_.cx) / camera_.fx, (v - camera_.cy) / camera_.fy, 1.0);
      t_[k] = kInf;
      hit_[k] = kNoHit;
    }
  }

  // Ground: the road at z = 0, everything beyond the curbs raised by curb_height.
  if (scene.has_ground) {
    for (size_t k = 0; k < dirs_.size(); ++k) {
      const Eigen::Vector3d& d = dirs_[k];
      if (d.z() > -1e-9) continue;
      const double t0 = -o.z() / d.z();
      if (!has_road) {
        t_[k] = t0;
        hit_[k] = kRoad;
        continue;
      }
      double s, da, db;
      const double th = (road.curb_height - o.z()) / d.z();
      const Eigen::Vector3d a = o + th * d;
      scene.path.road_coordinates(a.x(), a.y(), &s, &da);
      if (std::abs(da) >= hw) {
        t_[k] = th;
        hit_[k] = kSidewalk;
        continue;
      }
      const Eigen::Vector3d b = o + t0 * d;
      scene.path.road_coordinates(b.x(), b.y(), &s, &db);
      if (std::abs(db) < hw) {
        t_[k] = t0;
        hit_[k] = kRoad;
        continue;
      }
      // The ray crosses the curb face |d| = hw between a and b (secant steps).
      double ta = th, tb = t0, fa = std::abs(da) - hw, fb = std::abs(db) - hw;
      double t = tb;
      for (int it = 0; it < 3; ++it) {
        t = ta + (tb - ta) * (-fa) / (fb - fa);
        const Eigen::Vector3d p = o + t * d;
        double dd;
        scene.path.road_coordinates(p.x(), p.y(), &s, &dd);
        const double f = std::abs(dd) - hw;
        if (f < 0) {
          ta = t;
          fa = f;
        } else {
          tb = t;
          fb = f;
        }
      }
      t_[k] = t;
      hit_[k] = kCurb;
    }
  }

  // Solids, each tested only inside its screen rectangle.
  scene.primitives_at(time, &prims_);
  for (size_t i = 0; i < prims_.size(); ++i) {
    const Primitive& p = prims_[i];
    int x0, y0, x1, y1;
    if (!screen_rect(p, T_cam_world, camera_, &x0, &y0, &x1, &y1)) continue;
    for (int v = y0; v <= y1; ++v) {
      for (int u = x0; u <= x1; ++u) {
        const size_t k = size_t(v) * W + u;
        int8_t face = 0;
        const double t = hit_any(p, o, dirs_[k], &face);
        if (t < t_[k]) {
          t_[k] = t;
          hit_[k] = static_cast<int>(i);
          face_[k] = face;
        }
      }
    }
  }

  // Shading: Lambertian, world-anchored textures, so a static point looks the same
  // from every frame (what photometric consistency assumes) up to exposure.
  out->rgb.create(H, W, CV_8UC3);
  out->depth.create(H, W, CV_32FC1);
  out->moving.create(H, W, CV_8UC1);
  const float gain = static_cast<float>(exposure);
  const float tg = scene.texture_gain;
  if (scene.cast_shadows) shadows_.build(prims_);
  const Eigen::Vector3f sun = scene.sun.cast<float>();
  for (int v = 0; v < H; ++v) {
    auto* rgb = out->rgb.ptr<cv::Vec3b>(v);
    auto* depth = out->depth.ptr<float>(v);
    auto* moving = out->moving.ptr<uint8_t>(v);
    for (int u = 0; u < W; ++u) {
      const size_t k = size_t(v) * W + u;
      const Eigen::Vector3d& d = dirs_[k];
      Eigen::Vector3f c;
      moving[u] = 0;
      if (hit_[k] == kNoHit) {
        c = sky(d);
        depth[u] = 0.0f;
      } else {
        const double t = t_[k];
        depth[u] = static_cast<float>(t);
        const Eigen::Vector3d P = o + t * d;
        const double dist = t * d.norm();
        Eigen::Vector3f n(0, 0, 1);
        float shade_ground = 1.0f;
        double tu = 0, tv = 0;  // surface texture coordinates (metres)
        double fp = 0;          // the pixel's footprint on the surface (metres)
        uint32_t ts = scene.ground_seed;
        auto footprint = [&](const Eigen::Vector3f& nn) {
          const double cosi = std::abs(nn.cast<double>().dot(d)) / d.norm();
          return dist / camera_.fx / std::max(cosi, 0.08);
        };
        if (hit_[k] < 0) {
          // Road, sidewalk or curb.
          double s = 0, dd = 0;
          if (has_road) scene.path.road_coordinates(P.x(), P.y(), &s, &dd);
          const double ad = std::abs(dd);
          const uint32_t gs = scene.ground_seed;
          if (hit_[k] == kCurb) {
            const Eigen::Vector2d nrm = scene.path.at(s).normal() * (dd > 0 ? -1.0 : 1.0);
            n = Eigen::Vector3f(float(nrm.x()), float(nrm.y()), 0.0f);
          }
          fp = footprint(n);
          const float grain = tg * fbm(P.x(), P.y() + P.z(), 2.0, 5, fp, gs);
          const float blotch = tg * fbm(P.x(), P.y(), 0.15, 3, fp, gs + 17);
          tu = P.x();
          tv = P.y() + P.z();
          if (hit_[k] == kRoad && has_road) {
            float g = 0.33f + 0.07f * grain + 0.05f * blotch;
            const double lane = road.lane_width;
            const bool centre = ad > 0.08 && ad < 0.22;
            const bool dashes = std::abs(ad - lane) < 0.075 && fract(s / 9.0) < 0.33;
            const bool edge = std::abs(ad - road.lanes_per_side * lane) < 0.1;
            if (centre || dashes || edge) g = 0.82f + 0.04f * grain;
            c = Eigen::Vector3f(g, g, g * 1.02f);
          } else if (hit_[k] == kRoad) {  // test ground: a textured plane
            const float g = 0.45f + 0.15f * grain + 0.1f * blotch;
            c = Eigen::Vector3f(g, g * 0.95f, g * 0.9f);
          } else if (hit_[k] == kCurb) {
            const float g = 0.6f + 0.05f * grain;
            c = Eigen::Vector3f(g, g, g);
          } else if (ad < hw + road.sidewalk_width) {
            float g = 0.55f + 0.06f * grain + 0.04f * blotch;
            const bool joint = fract(s) < 0.04 || fract(ad - hw) < 0.04;
            if (joint) g -= 0.12f;
            c = Eigen::Vector3f(g, g * 0.98f, g * 0.95f);
          } else {  // verge: grass and dirt
            const float g = 0.3f + 0.1f * grain + 0.08f * blotch;
            c = Eigen::Vector3f(g * 0.8f, g * 1.1f, g * 0.55f);
          }
          // Darker patches (cloud / building shadows), low frequency.
          if (scene.shadow_strength > 0) {
            const float patch = value_noise(P.x() * 0.04, P.y() * 0.04, gs + 5);
            shade_ground = 1.0f - float(scene.shadow_strength) * smoothstep(0.1f, 0.4f, patch);
          }
        } else {
          const Primitive& p = prims_[hit_[k]];
          if (p.object >= 0 && scene.objects[p.object].moving) moving[u] = 255;
          if (p.shape == Shape::kBox) {
            const int axis = face_[k] / 2;
            const double sign = (face_[k] % 2) ? 1.0 : -1.0;  // side of the entry face
            const double cy = std::cos(p.yaw), sy = std::sin(p.yaw);
            const Eigen::Vector3d r = P - p.centre;
            const double l[3] = {cy * r.x() + sy * r.y(), -sy * r.x() + cy * r.y(), r.z()};
            Eigen::Vector3d nl = Eigen::Vector3d::Zero();
            nl[axis] = sign;  // outward normal of the entry face
            n = Eigen::Vector3f(float(cy * nl.x() - sy * nl.y()), float(sy * nl.x() + cy * nl.y()),
                                float(nl.z()));
            if (axis == 2) {
              tu = l[0];
              tv = l[1];
            } else {
              tu = axis == 0 ? l[1] : l[0];
              tv = l[2] + p.half.z();  // height above the box bottom
            }
          } else if (p.shape == Shape::kCylinder) {
            const Eigen::Vector2d r(P.x() - p.centre.x(), P.y() - p.centre.y());
            n = Eigen::Vector3f(float(r.x()), float(r.y()), 0.0f).normalized();
            tu = std::atan2(r.y(), r.x()) * p.half.x();
            tv = P.z();
          } else {
            n = (P - p.centre).cast<float>().normalized();
            tu = P.x() + 0.7 * P.z();
            tv = P.y() - 0.6 * P.z();
          }
          fp = footprint(n);
          ts = p.texture_seed;
          const bool top = p.shape == Shape::kBox && face_[k] / 2 == 2;
          switch (p.material) {
            case Material::kFacade: {
              c = p.albedo * (1.0f + 0.25f * tg * fbm(tu, tv, 0.6, 5, fp, ts));
              const double floor_h = 3.2, bay = 3.0;
              const double wu = fract(tu / bay + 0.5 * (ts % 7)), wv = fract((tv - 1.0) / floor_h);
              const bool window = !top && tv > 2.0 && tv < 2 * p.half.z() - 1.0 && wu > 0.22 &&
                                  wu < 0.78 && wv > 0.25 && wv < 0.75;
              if (window)
                c = Eigen::Vector3f(0.12f, 0.15f, 0.2f) *
                    (1.0f + 0.3f * fbm(tu, tv, 1.5, 3, fp, ts + 3));
              if (top) c = Eigen::Vector3f(0.3f, 0.3f, 0.32f);
              break;
            }
            case Material::kPlainWall:
              c = p.albedo * (1.0f + 0.03f * fbm(tu, tv, 0.3, 2, fp, ts));
              break;
            case Material::kFoliage:
              c = p.albedo * (1.0f + std::min(0.6f * tg, 0.9f) * fbm(tu, tv, 1.5, 4, fp, ts));
              break;
            case Material::kCarGlass:
              c = p.albedo * (1.0f + 0.2f * tg * fbm(tu, tv, 1.0, 3, fp, ts));
              break;
            default:
              c = p.albedo * (1.0f + 0.15f * tg * fbm(tu, tv, 1.0, 5, fp, ts));
              break;
          }
        }
        if (scene.detail > 0.0f)  // fine detail: grit, joints, stains (fades with distance)
          c *= 1.0f + scene.detail * fbm(tu, tv, 6.0, 3, fp, ts + 29);
        float direct = std::max(0.0f, n.dot(sun));
        if (direct > 0.0f && scene.cast_shadows &&
            shadows_.occluded(prims_, P + 1e-3 * n.cast<double>(), scene.sun))
          direct = 0.0f;
        const float lambert = scene.ambient + (1.0f - scene.ambient) * direct;
        c *= lambert * shade_ground;
      }
      c = c.cwiseProduct(scene.light) * gain;
      rgb[u] = cv::Vec3b(cv::saturate_cast<uint8_t>(c.x() * 255.0f + 0.5f),
                         cv::saturate_cast<uint8_t>(c.y() * 255.0f + 0.5f),
                         cv::saturate_cast<uint8_t>(c.z() * 255.0f + 0.5f));
    }
  }
}

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
