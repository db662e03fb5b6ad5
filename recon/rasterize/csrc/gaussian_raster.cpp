// Tile-based Gaussian splatting on the CPU with OpenMP: EWA projection, per-tile depth sort,
// front-to-back alpha compositing with early termination, and the analytic backward of both.
//
// Conventions (same as recon/rasterize/torch_backend.py, which the tests compare against):
// - quaternions xyzw (normalised here), world-to-camera 4x4 view matrix, OpenCV K;
// - pixel (row i, col j) has its centre at (j + 0.5, i + 0.5);
// - power = -0.5 (a dx^2 + c dy^2) - b dx dy with dx = mean2d - pixel centre, conic [a, b, c];
// - alpha = min(0.99, opacity * exp(power)); skipped when power > 0, power < -10 or alpha < 1/255;
// - a pixel stops before the Gaussian that would bring its transmittance under 1e-4;
// - the screen radius is exact for that cutoff: sqrt(2 ln(255 opacity) * lambda_max), so culling
//   by tiles changes nothing against a dense reference.
// The backward walks each tile's list back to front (transmittance recovered by division) and
// writes one gradient row per (tile, Gaussian) pair, reduced afterwards: no atomics, deterministic.

#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <type_traits>
#include <vector>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#ifdef _OPENMP
#include <omp.h>
#endif

namespace {

constexpr double kAlphaMin = 1.0 / 255.0;
constexpr double kAlphaMax = 0.99;
constexpr double kTransmittanceMin = 1e-4;
constexpr double kPowerMin = -10.0;
constexpr int kMaxChannels = 64;

template <typename T>
void quat_to_rot(const T* q_raw, T* R, T* q_out) {
  // q_raw xyzw, not necessarily unit. R row-major 3x3.
  const T n = std::sqrt(q_raw[0] * q_raw[0] + q_raw[1] * q_raw[1] + q_raw[2] * q_raw[2] + q_raw[3] * q_raw[3]);
  const T x = q_raw[0] / n, y = q_raw[1] / n, z = q_raw[2] / n, w = q_raw[3] / n;
  q_out[0] = x, q_out[1] = y, q_out[2] = z, q_out[3] = w;
  R[0] = 1 - 2 * (y * y + z * z), R[1] = 2 * (x * y - w * z), R[2] = 2 * (x * z + w * y);
  R[3] = 2 * (x * y + w * z), R[4] = 1 - 2 * (x * x + z * z), R[5] = 2 * (y * z - w * x);
  R[6] = 2 * (x * z - w * y), R[7] = 2 * (y * z + w * x), R[8] = 1 - 2 * (x * x + y * y);
}

// Quantities of one projected Gaussian that both passes need.
template <typename T>
struct Projected {
  T p[3];        // camera-frame centre
  T Rq[9];       // rotation of the Gaussian
  T q[4];        // unit quaternion xyzw
  T M[9];        // Rq * diag(s)
  T Sc[9];       // camera-frame 3D covariance
  T J[6];        // 2x3 EWA Jacobian
  T S2[3];       // 2D covariance [a, b, c] (with eps2d)
};

template <typename T>
void project_one(const T* mean, const T* quat, const T* scale, const T* V, const T* K, T eps2d, Projected<T>& o) {
  for (int r = 0; r < 3; ++r) o.p[r] = V[4 * r] * mean[0] + V[4 * r + 1] * mean[1] + V[4 * r + 2] * mean[2] + V[4 * r + 3];
  quat_to_rot(quat, o.Rq, o.q);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) o.M[3 * r + c] = o.Rq[3 * r + c] * scale[c];
  // Sigma_world = M M^T; Sigma_cam = W Sigma_world W^T with W the view rotation.
  T Sw[9];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) Sw[3 * r + c] = o.M[3 * r] * o.M[3 * c] + o.M[3 * r + 1] * o.M[3 * c + 1] + o.M[3 * r + 2] * o.M[3 * c + 2];
  T WS[9];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) WS[3 * r + c] = V[4 * r] * Sw[c] + V[4 * r + 1] * Sw[3 + c] + V[4 * r + 2] * Sw[6 + c];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) o.Sc[3 * r + c] = WS[3 * r] * V[4 * c] + WS[3 * r + 1] * V[4 * c + 1] + WS[3 * r + 2] * V[4 * c + 2];
  const T fx = K[0], fy = K[4], z = o.p[2];
  o.J[0] = fx / z, o.J[1] = 0, o.J[2] = -fx * o.p[0] / (z * z);
  o.J[3] = 0, o.J[4] = fy / z, o.J[5] = -fy * o.p[1] / (z * z);
  T JS[6];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c) JS[3 * r + c] = o.J[3 * r] * o.Sc[c] + o.J[3 * r + 1] * o.Sc[3 + c] + o.J[3 * r + 2] * o.Sc[6 + c];
  o.S2[0] = JS[0] * o.J[0] + JS[1] * o.J[1] + JS[2] * o.J[2] + eps2d;
  o.S2[1] = JS[0] * o.J[3] + JS[1] * o.J[4] + JS[2] * o.J[5];
  o.S2[2] = JS[3] * o.J[3] + JS[4] * o.J[4] + JS[5] * o.J[5] + eps2d;
}

template <typename T>
void project_forward_impl(const T* means, const T* quats, const T* scales, const T* opac, const T* V, const T* K,
                          int64_t N, int W, int H, T near_plane, T eps2d, T* means2d, T* conics, T* depths,
                          int32_t* radii) {
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < N; ++i) {
    radii[i] = 0;
    means2d[2 * i] = means2d[2 * i + 1] = 0;
    conics[3 * i] = conics[3 * i + 1] = conics[3 * i + 2] = 0;
    Projected<T> o;
    project_one(means + 3 * i, quats + 4 * i, scales + 3 * i, V, K, eps2d, o);
    depths[i] = o.p[2];
    if (o.p[2] < near_plane || opac[i] < kAlphaMin) continue;
    const T a = o.S2[0], b = o.S2[1], c = o.S2[2];
    const T det = a * c - b * b;
    if (!(det > 0)) continue;
    const T u = K[0] * o.p[0] / o.p[2] + K[2], v = K[4] * o.p[1] / o.p[2] + K[5];
    const T mid = 0.5 * (a + c);
    const T lam = mid + std::sqrt(std::max(T(0.1), mid * mid - det));
    const T extent = std::sqrt(2 * std::log(opac[i] / T(kAlphaMin)));
    const T r = std::ceil(extent * std::sqrt(lam));
    if (u + r < 0 || u - r > W || v + r < 0 || v - r > H) continue;
    means2d[2 * i] = u, means2d[2 * i + 1] = v;
    conics[3 * i] = c / det, conics[3 * i + 1] = -b / det, conics[3 * i + 2] = a / det;
    radii[i] = static_cast<int32_t>(r);
  }
}

template <typename T>
void project_backward_impl(const T* means, const T* quats, const T* scales, const T* V, const T* K,
                           const int32_t* radii, const T* v_means2d, const T* v_conics, const T* v_depths,
                           int64_t N, T eps2d, T* v_means, T* v_quats, T* v_scales) {
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < N; ++i) {
    for (int k = 0; k < 3; ++k) v_means[3 * i + k] = v_scales[3 * i + k] = 0;
    for (int k = 0; k < 4; ++k) v_quats[4 * i + k] = 0;
    Projected<T> o;
    project_one(means + 3 * i, quats + 4 * i, scales + 3 * i, V, K, eps2d, o);
    T vp[3] = {0, 0, v_depths[i]};
    if (radii[i] > 0) {
      const T fx = K[0], fy = K[4], x = o.p[0], y = o.p[1], z = o.p[2];
      // mean2d = (fx x / z + cx, fy y / z + cy)
      const T gu = v_means2d[2 * i], gv = v_means2d[2 * i + 1];
      vp[0] += gu * fx / z;
      vp[1] += gv * fy / z;
      vp[2] += -gu * fx * x / (z * z) - gv * fy * y / (z * z);
      // conic = inverse(S2); dL/dS2 = -Q G Q with G the symmetric gradient of the conic.
      const T a = o.S2[0], b = o.S2[1], c = o.S2[2];
      const T det = a * c - b * b;
      const T Q[4] = {c / det, -b / det, -b / det, a / det};
      const T G[4] = {v_conics[3 * i], T(0.5) * v_conics[3 * i + 1], T(0.5) * v_conics[3 * i + 1], v_conics[3 * i + 2]};
      T QG[4], GS2[4];
      for (int r = 0; r < 2; ++r)
        for (int cc = 0; cc < 2; ++cc) QG[2 * r + cc] = Q[2 * r] * G[cc] + Q[2 * r + 1] * G[2 + cc];
      for (int r = 0; r < 2; ++r)
        for (int cc = 0; cc < 2; ++cc) GS2[2 * r + cc] = -(QG[2 * r] * Q[cc] + QG[2 * r + 1] * Q[2 + cc]);
      // S2 = J Sc J^T: dL/dSc = J^T GS2 J, dL/dJ = 2 GS2 J Sc.
      T GJ[6];
      for (int r = 0; r < 2; ++r)
        for (int cc = 0; cc < 3; ++cc) GJ[3 * r + cc] = GS2[2 * r] * o.J[cc] + GS2[2 * r + 1] * o.J[3 + cc];
      T vSc[9];
      for (int r = 0; r < 3; ++r)
        for (int cc = 0; cc < 3; ++cc) vSc[3 * r + cc] = o.J[r] * GJ[cc] + o.J[3 + r] * GJ[3 + cc];
      T vJ[6];
      for (int r = 0; r < 2; ++r)
        for (int cc = 0; cc < 3; ++cc)
          vJ[3 * r + cc] = 2 * (GJ[3 * r] * o.Sc[cc] + GJ[3 * r + 1] * o.Sc[3 + cc] + GJ[3 * r + 2] * o.Sc[6 + cc]);
      // J = [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]]
      const T z2 = z * z, z3 = z2 * z;
      vp[0] += vJ[2] * (-fx / z2);
      vp[1] += vJ[5] * (-fy / z2);
      vp[2] += vJ[0] * (-fx / z2) + vJ[2] * (2 * fx * x / z3) + vJ[4] * (-fy / z2) + vJ[5] * (2 * fy * y / z3);
      // Sc = W Sw W^T: dL/dSw = W^T vSc W.
      T tmp[9], vSw[9];
      for (int r = 0; r < 3; ++r)
        for (int cc = 0; cc < 3; ++cc)
          tmp[3 * r + cc] = V[r] * vSc[cc] + V[4 + r] * vSc[3 + cc] + V[8 + r] * vSc[6 + cc];  // W^T vSc
      for (int r = 0; r < 3; ++r)
        for (int cc = 0; cc < 3; ++cc)
          vSw[3 * r + cc] = tmp[3 * r] * V[cc] + tmp[3 * r + 1] * V[4 + cc] + tmp[3 * r + 2] * V[8 + cc];
      // Sw = M M^T: dL/dM = (vSw + vSw^T) M; M = Rq diag(s).
      T vM[9];
      for (int r = 0; r < 3; ++r)
        for (int cc = 0; cc < 3; ++cc) {
          T s = 0;
          for (int k = 0; k < 3; ++k) s += (vSw[3 * r + k] + vSw[3 * k + r]) * o.M[3 * k + cc];
          vM[3 * r + cc] = s;
        }
      T vR[9];
      for (int r = 0; r < 3; ++r)
        for (int cc = 0; cc < 3; ++cc) {
          vR[3 * r + cc] = vM[3 * r + cc] * scales[3 * i + cc];
          v_scales[3 * i + cc] += vM[3 * r + cc] * o.Rq[3 * r + cc];
        }
      const T qx = o.q[0], qy = o.q[1], qz = o.q[2], qw = o.q[3];
      const T gx = 2 * (qy * vR[1] + qz * vR[2] + qy * vR[3] - 2 * qx * vR[4] - qw * vR[5] + qz * vR[6] + qw * vR[7] -
                        2 * qx * vR[8]);
      const T gy = 2 * (-2 * qy * vR[0] + qx * vR[1] + qw * vR[2] + qx * vR[3] + qz * vR[5] - qw * vR[6] + qz * vR[7] -
                        2 * qy * vR[8]);
      const T gz = 2 * (-2 * qz * vR[0] - qw * vR[1] + qx * vR[2] + qw * vR[3] - 2 * qz * vR[4] + qy * vR[5] +
                        qx * vR[6] + qy * vR[7]);
      const T gw = 2 * (-qz * vR[1] + qy * vR[2] + qz * vR[3] - qx * vR[5] - qy * vR[6] + qx * vR[7]);
      // Normalisation q = q_raw / |q_raw|.
      const T* qr = quats + 4 * i;
      const T n = std::sqrt(qr[0] * qr[0] + qr[1] * qr[1] + qr[2] * qr[2] + qr[3] * qr[3]);
      const T dot = gx * qx + gy * qy + gz * qz + gw * qw;
      v_quats[4 * i] = (gx - dot * qx) / n;
      v_quats[4 * i + 1] = (gy - dot * qy) / n;
      v_quats[4 * i + 2] = (gz - dot * qz) / n;
      v_quats[4 * i + 3] = (gw - dot * qw) / n;
    }
    // p = W mean + t: dL/dmean = W^T vp.
    for (int k = 0; k < 3; ++k) v_means[3 * i + k] = V[k] * vp[0] + V[4 + k] * vp[1] + V[8 + k] * vp[2];
  }
}

struct Binning {
  std::vector<int64_t> offsets;  // [n_tiles + 1]
  std::vector<int64_t> ids;      // [n_pairs] Gaussian ids, depth-sorted within each tile
};

template <typename T>
Binning bin_gaussians(const T* means2d, const T* depths, const int32_t* radii, int64_t N, int W, int H, int ts) {
  const int tiles_x = (W + ts - 1) / ts, tiles_y = (H + ts - 1) / ts;
  const int64_t n_tiles = int64_t(tiles_x) * tiles_y;
  std::vector<int> rect(4 * N);
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < N; ++i) {
    rect[4 * i] = rect[4 * i + 1] = rect[4 * i + 2] = rect[4 * i + 3] = 0;
    if (radii[i] <= 0) continue;
    const T u = means2d[2 * i], v = means2d[2 * i + 1], r = radii[i];
    // Pixels whose centre lies within r of the mean: j + 0.5 in [u - r, u + r].
    const int j0 = std::max(0, int(std::ceil(u - r - 0.5))), j1 = std::min(W - 1, int(std::floor(u + r - 0.5)));
    const int i0 = std::max(0, int(std::ceil(v - r - 0.5))), i1 = std::min(H - 1, int(std::floor(v + r - 0.5)));
    if (j1 < j0 || i1 < i0) continue;
    rect[4 * i] = j0 / ts, rect[4 * i + 1] = j1 / ts + 1, rect[4 * i + 2] = i0 / ts, rect[4 * i + 3] = i1 / ts + 1;
  }
  std::vector<int64_t> counts(n_tiles + 1, 0);
  for (int64_t i = 0; i < N; ++i)
    for (int ty = rect[4 * i + 2]; ty < rect[4 * i + 3]; ++ty)
      for (int tx = rect[4 * i]; tx < rect[4 * i + 1]; ++tx) counts[int64_t(ty) * tiles_x + tx + 1]++;
  Binning b;
  b.offsets.resize(n_tiles + 1);
  std::partial_sum(counts.begin(), counts.end(), b.offsets.begin());
  b.ids.resize(b.offsets[n_tiles]);
  // Visit Gaussians front to back once, so every tile's list comes out depth-sorted (ties by id).
  std::vector<int64_t> order;
  order.reserve(N);
  for (int64_t i = 0; i < N; ++i)
    if (rect[4 * i + 1] > rect[4 * i]) order.push_back(i);
  std::sort(order.begin(), order.end(),
            [depths](int64_t a, int64_t c) { return depths[a] < depths[c] || (depths[a] == depths[c] && a < c); });
  std::vector<int64_t> fill(b.offsets.begin(), b.offsets.end() - 1);
  for (const int64_t i : order)
    for (int ty = rect[4 * i + 2]; ty < rect[4 * i + 3]; ++ty)
      for (int tx = rect[4 * i]; tx < rect[4 * i + 1]; ++tx) b.ids[fill[int64_t(ty) * tiles_x + tx]++] = i;
  return b;
}

// Pixel range of a tile that a Gaussian can reach with alpha >= 1/255: the axis-aligned box of
// its cutoff ellipse (x^T S^-1 x >= dx^2 / S_xx), padded by 1e-3 px so nothing it reaches is missed.
template <typename T>
inline bool pixel_box(const T* m2, const T* co, T opacity, int x0, int y0, int x1, int y1, int& j0, int& j1, int& i0,
                      int& i1) {
  const T det = co[0] * co[2] - co[1] * co[1];
  if (!(det > 0) || opacity < T(kAlphaMin)) return false;
  const T e2 = 2 * std::log(opacity / T(kAlphaMin));
  const T rx = std::sqrt(e2 * co[2] / det) + T(1e-3), ry = std::sqrt(e2 * co[0] / det) + T(1e-3);
  j0 = std::max(x0, int(std::ceil(m2[0] - rx - T(0.5))));
  j1 = std::min(x1 - 1, int(std::floor(m2[0] + rx - T(0.5))));
  i0 = std::max(y0, int(std::ceil(m2[1] - ry - T(0.5))));
  i1 = std::min(y1 - 1, int(std::floor(m2[1] + ry - T(0.5))));
  return j0 <= j1 && i0 <= i1;
}

// Columns of pixel row `py` (centre) inside the cutoff ellipse a dx^2 + 2b dx dy + c dy^2 <= e2,
// padded by 1e-3 px and clipped to [j0, j1]. Returns false when the row misses the ellipse.
template <typename T>
inline bool row_range(const T* m2, const T* co, T e2, T py, int j0, int j1, int& c0, int& c1) {
  const T dy = m2[1] - py;
  const T disc = co[1] * co[1] * dy * dy - co[0] * (co[2] * dy * dy - e2);
  if (disc < 0) return false;
  const T root = std::sqrt(disc);
  // dx = mean_x - px in [(-b dy - root) / a, (-b dy + root) / a]  =>  px range below.
  const T lo = m2[0] - (-co[1] * dy + root) / co[0] - T(1e-3), hi = m2[0] - (-co[1] * dy - root) / co[0] + T(1e-3);
  c0 = std::max(j0, int(std::ceil(lo - T(0.5))));
  c1 = std::min(j1, int(std::floor(hi - T(0.5))));
  return c0 <= c1;
}

template <typename T>
inline bool alpha_at(const T* m2, const T* co, T opacity, T px, T py, T& alpha, T& gauss, T& dx, T& dy) {
  dx = m2[0] - px, dy = m2[1] - py;
  const T power = T(-0.5) * (co[0] * dx * dx + co[2] * dy * dy) - co[1] * dx * dy;
  if (power > 0 || power < T(kPowerMin)) return false;
  gauss = std::exp(power);
  alpha = std::min(T(kAlphaMax), opacity * gauss);
  return alpha >= T(kAlphaMin);
}

// Visits the pixels of a tile [x0,x1) x [y0,y1) (width tw) that Gaussian (m2, co, opacity) reaches
// with alpha >= 1/255: skip(p) is asked first (cheap state checks), then visit(p, alpha, gauss, dx, dy).
// Forward and backward share it, so both passes cover exactly the same pixels.
template <typename T, typename Skip, typename Visit>
inline void for_each_pixel(const T* m2, const T* co, T opacity, int x0, int y0, int x1, int y1, int tw, Skip&& skip,
                           Visit&& visit) {
  int j0, j1, i0, i1;
  if (!pixel_box(m2, co, opacity, x0, y0, x1, y1, j0, j1, i0, i1)) return;
  const T e2 = 2 * std::log(opacity / T(kAlphaMin));
  for (int pi = i0; pi <= i1; ++pi) {
    int c0, c1;
    if (!row_range(m2, co, e2, pi + T(0.5), j0, j1, c0, c1)) continue;
    for (int pj = c0; pj <= c1; ++pj) {
      const int p = (pi - y0) * tw + (pj - x0);
      if (skip(p)) continue;
      T alpha, gauss, dx, dy;
      if (!alpha_at(m2, co, opacity, pj + T(0.5), pi + T(0.5), alpha, gauss, dx, dy)) continue;
      visit(p, alpha, gauss, dx, dy);
    }
  }
}

template <typename T, int CT>
void composite_forward_impl(const T* means2d, const T* conics, const T* opac, const T* values, const Binning& b,
                            int C_runtime, int W, int H, int ts, T* out, T* final_T, int32_t* n_contrib) {
  const int C = CT > 0 ? CT : C_runtime;  // compile-time channel count for the common cases
  const int tiles_x = (W + ts - 1) / ts, tiles_y = (H + ts - 1) / ts;
  const int64_t n_tiles = int64_t(tiles_x) * tiles_y;
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t t = 0; t < n_tiles; ++t) {
    const int tx = int(t % tiles_x), ty = int(t / tiles_x);
    const int x0 = tx * ts, y0 = ty * ts, x1 = std::min(W, x0 + ts), y1 = std::min(H, y0 + ts);
    const int tw = x1 - x0, np = tw * (y1 - y0);
    std::vector<T> Tpix(np, T(1)), acc(size_t(np) * C, T(0));
    std::vector<int32_t> last(np, 0);
    std::vector<char> done(np, 0);
    int n_done = 0;
    for (int64_t k = b.offsets[t]; k < b.offsets[t + 1] && n_done < np; ++k) {
      const int64_t g = b.ids[k];
      const T* m2 = means2d + 2 * g;
      const T* co = conics + 3 * g;
      const T* val = values + g * C;
      for_each_pixel(
          m2, co, opac[g], x0, y0, x1, y1, tw, [&](int p) { return done[p] != 0; },
          [&](int p, T alpha, T, T, T) {
            const T nextT = Tpix[p] * (1 - alpha);
            if (nextT < T(kTransmittanceMin)) {
              done[p] = 1;
              ++n_done;
              return;
            }
            const T w = alpha * Tpix[p];
            T* a = acc.data() + size_t(p) * C;
            for (int c = 0; c < C; ++c) a[c] += w * val[c];
            Tpix[p] = nextT;
            last[p] = int32_t(k - b.offsets[t] + 1);
          });
    }
    for (int p = 0; p < np; ++p) {
      const int64_t pix = int64_t(y0 + p / tw) * W + x0 + p % tw;
      final_T[pix] = Tpix[p];
      n_contrib[pix] = last[p];
      for (int c = 0; c < C; ++c) out[pix * C + c] = acc[size_t(p) * C + c];
    }
  }
}

template <typename T, int CT>
void composite_backward_impl(const T* means2d, const T* conics, const T* opac, const T* values, const Binning& b,
                             const T* final_T, const int32_t* n_contrib, const T* v_out, const T* v_T, int C_runtime,
                             int C_geom, int W,
                             int H, int ts, int64_t N, T* v_means2d, T* v_conics, T* v_opac, T* v_values) {
  const int C = CT > 0 ? CT : C_runtime;
  const int tiles_x = (W + ts - 1) / ts, tiles_y = (H + ts - 1) / ts;
  const int64_t n_tiles = int64_t(tiles_x) * tiles_y;
  const int R = 6 + C;  // gradient row per pair: mean2d (2), conic (3), opacity (1), values (C)
  std::vector<T> rows(size_t(b.offsets[n_tiles]) * R, T(0));
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t t = 0; t < n_tiles; ++t) {
    const int tx = int(t % tiles_x), ty = int(t / tiles_x);
    const int x0 = tx * ts, y0 = ty * ts, x1 = std::min(W, x0 + ts), y1 = std::min(H, y0 + ts);
    const int tw = x1 - x0, np = tw * (y1 - y0);
    std::vector<T> Tcur(np), Tfin(np), gT(np), accum(size_t(np) * C, T(0)), gout(size_t(np) * C);
    std::vector<int32_t> last(np);
    int max_last = 0;
    for (int p = 0; p < np; ++p) {
      const int64_t pix = int64_t(y0 + p / tw) * W + x0 + p % tw;
      Tcur[p] = Tfin[p] = final_T[pix];
      gT[p] = v_T[pix];
      last[p] = n_contrib[pix];
      max_last = std::max(max_last, last[p]);
      for (int c = 0; c < C; ++c) gout[size_t(p) * C + c] = v_out[pix * C + c];
    }
    for (int k = max_last - 1; k >= 0; --k) {
      const int64_t pair = b.offsets[t] + k;
      const int64_t g = b.ids[pair];
      const T* m2 = means2d + 2 * g;
      const T* co = conics + 3 * g;
      const T* val = values + g * C;
      T row[6 + kMaxChannels];
      std::fill(row, row + R, T(0));
      bool touched = false;
      for_each_pixel(
          m2, co, opac[g], x0, y0, x1, y1, tw, [&](int p) { return k >= last[p]; },
          [&](int p, T alpha, T gauss, T dx, T dy) {
            const T inv_one_minus = 1 / (1 - alpha);
            const T Ti = Tcur[p] * inv_one_minus;
            touched = true;
            const T w = alpha * Ti;
            T* ac = accum.data() + size_t(p) * C;
            const T* go = gout.data() + size_t(p) * C;
            T v_alpha = 0;
            for (int c = 0; c < C; ++c) row[6 + c] += w * go[c];
            // Only the first C_geom channels send gradients into the geometry (mean2d, conic, opacity).
            for (int c = 0; c < C_geom; ++c) {
              v_alpha += go[c] * (val[c] - ac[c]);
              ac[c] = alpha * val[c] + (1 - alpha) * ac[c];
            }
            v_alpha = v_alpha * Ti - gT[p] * Tfin[p] * inv_one_minus;
            Tcur[p] = Ti;
            if (opac[g] * gauss > T(kAlphaMax)) return;  // clamped: alpha does not depend on the inputs
            row[5] += v_alpha * gauss;
            const T v_power = v_alpha * alpha;
            row[0] += -v_power * (co[0] * dx + co[1] * dy);
            row[1] += -v_power * (co[1] * dx + co[2] * dy);
            row[2] += T(-0.5) * v_power * dx * dx;
            row[3] += -v_power * dx * dy;
            row[4] += T(-0.5) * v_power * dy * dy;
          });
      if (touched) std::copy(row, row + R, rows.data() + size_t(pair) * R);
    }
  }
  std::fill(v_means2d, v_means2d + 2 * N, T(0));
  std::fill(v_conics, v_conics + 3 * N, T(0));
  std::fill(v_opac, v_opac + N, T(0));
  std::fill(v_values, v_values + N * C, T(0));
  const int64_t n_pairs = b.offsets[n_tiles];
  for (int64_t pair = 0; pair < n_pairs; ++pair) {
    const int64_t g = b.ids[pair];
    const T* row = rows.data() + size_t(pair) * R;
    v_means2d[2 * g] += row[0], v_means2d[2 * g + 1] += row[1];
    v_conics[3 * g] += row[2], v_conics[3 * g + 1] += row[3], v_conics[3 * g + 2] += row[4];
    v_opac[g] += row[5];
    for (int c = 0; c < C; ++c) v_values[g * C + c] += row[6 + c];
  }
}

// Calls fn(std::integral_constant<int, CT>) with CT = C for common channel counts, else 0 (runtime).
template <typename F>
void dispatch_channels(int C, F&& fn) {
  switch (C) {
    case 4: fn(std::integral_constant<int, 4>{}); break;
    case 7: fn(std::integral_constant<int, 7>{}); break;
    case 12: fn(std::integral_constant<int, 12>{}); break;
    case 20: fn(std::integral_constant<int, 20>{}); break;
    default: fn(std::integral_constant<int, 0>{}); break;
  }
}

void check_input(const torch::Tensor& t, const char* name, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
  TORCH_CHECK(t.dim() == dim, name, " must have ", dim, " dimensions");
}

}  // namespace

std::vector<torch::Tensor> project_forward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                           torch::Tensor opacities, torch::Tensor viewmat, torch::Tensor K,
                                           int64_t width, int64_t height, double near_plane, double eps2d) {
  check_input(means, "means", 2);
  const int64_t N = means.size(0);
  auto means2d = torch::zeros({N, 2}, means.options());
  auto conics = torch::zeros({N, 3}, means.options());
  auto depths = torch::zeros({N}, means.options());
  auto radii = torch::zeros({N}, means.options().dtype(torch::kInt32));
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "project_forward", [&] {
    project_forward_impl<scalar_t>(means.data_ptr<scalar_t>(), quats.data_ptr<scalar_t>(), scales.data_ptr<scalar_t>(),
                                   opacities.data_ptr<scalar_t>(), viewmat.data_ptr<scalar_t>(),
                                   K.data_ptr<scalar_t>(), N, int(width), int(height), scalar_t(near_plane),
                                   scalar_t(eps2d), means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(),
                                   depths.data_ptr<scalar_t>(), radii.data_ptr<int32_t>());
  });
  return {means2d, conics, depths, radii};
}

std::vector<torch::Tensor> project_backward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                            torch::Tensor viewmat, torch::Tensor K, torch::Tensor radii,
                                            torch::Tensor v_means2d, torch::Tensor v_conics, torch::Tensor v_depths,
                                            double eps2d) {
  const int64_t N = means.size(0);
  auto v_means = torch::zeros_like(means);
  auto v_quats = torch::zeros_like(quats);
  auto v_scales = torch::zeros_like(scales);
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "project_backward", [&] {
    project_backward_impl<scalar_t>(
        means.data_ptr<scalar_t>(), quats.data_ptr<scalar_t>(), scales.data_ptr<scalar_t>(),
        viewmat.data_ptr<scalar_t>(), K.data_ptr<scalar_t>(), radii.data_ptr<int32_t>(), v_means2d.data_ptr<scalar_t>(),
        v_conics.data_ptr<scalar_t>(), v_depths.data_ptr<scalar_t>(), N, scalar_t(eps2d), v_means.data_ptr<scalar_t>(),
        v_quats.data_ptr<scalar_t>(), v_scales.data_ptr<scalar_t>());
  });
  return {v_means, v_quats, v_scales};
}

// Returns accumulated values [H, W, C], final transmittance [H, W], last contributor per pixel
// [H, W], and the binning (tile offsets, sorted ids) for the backward.
std::vector<torch::Tensor> composite_forward(torch::Tensor means2d, torch::Tensor conics, torch::Tensor opacities,
                                             torch::Tensor values, torch::Tensor depths, torch::Tensor radii,
                                             int64_t width, int64_t height, int64_t tile_size) {
  check_input(values, "values", 2);
  const int64_t N = values.size(0), C = values.size(1);
  TORCH_CHECK(C <= kMaxChannels, "at most ", kMaxChannels, " channels");
  auto out = torch::zeros({height, width, C}, values.options());
  auto final_T = torch::ones({height, width}, values.options());
  auto n_contrib = torch::zeros({height, width}, values.options().dtype(torch::kInt32));
  torch::Tensor offsets_t, ids_t;
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "composite_forward", [&] {
    Binning b = bin_gaussians<scalar_t>(means2d.data_ptr<scalar_t>(), depths.data_ptr<scalar_t>(),
                                        radii.data_ptr<int32_t>(), N, int(width), int(height), int(tile_size));
    dispatch_channels(int(C), [&](auto ct) {
    composite_forward_impl<scalar_t, decltype(ct)::value>(means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(),
                                     opacities.data_ptr<scalar_t>(), values.data_ptr<scalar_t>(), b, int(C),
                                     int(width), int(height), int(tile_size), out.data_ptr<scalar_t>(),
                                     final_T.data_ptr<scalar_t>(), n_contrib.data_ptr<int32_t>());
    });
    offsets_t = torch::from_blob(b.offsets.data(), {int64_t(b.offsets.size())}, torch::kInt64).clone();
    ids_t = torch::from_blob(b.ids.data(), {int64_t(b.ids.size())}, torch::kInt64).clone();
  });
  return {out, final_T, n_contrib, offsets_t, ids_t};
}

std::vector<torch::Tensor> composite_backward(torch::Tensor means2d, torch::Tensor conics, torch::Tensor opacities,
                                              torch::Tensor values, torch::Tensor offsets, torch::Tensor ids,
                                              torch::Tensor final_T, torch::Tensor n_contrib, torch::Tensor v_out,
                                              torch::Tensor v_T, int64_t geom_channels, int64_t width, int64_t height,
                                              int64_t tile_size) {
  const int64_t N = values.size(0), C = values.size(1);
  Binning b;
  b.offsets.assign(offsets.data_ptr<int64_t>(), offsets.data_ptr<int64_t>() + offsets.numel());
  b.ids.assign(ids.data_ptr<int64_t>(), ids.data_ptr<int64_t>() + ids.numel());
  auto v_means2d = torch::zeros_like(means2d);
  auto v_conics = torch::zeros_like(conics);
  auto v_opac = torch::zeros_like(opacities);
  auto v_values = torch::zeros_like(values);
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "composite_backward", [&] {
    dispatch_channels(int(C), [&](auto ct) {
    composite_backward_impl<scalar_t, decltype(ct)::value>(
        means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(), opacities.data_ptr<scalar_t>(),
        values.data_ptr<scalar_t>(), b, final_T.data_ptr<scalar_t>(), n_contrib.data_ptr<int32_t>(),
        v_out.data_ptr<scalar_t>(), v_T.data_ptr<scalar_t>(), int(C), int(std::min(geom_channels, C)), int(width), int(height), int(tile_size), N,
        v_means2d.data_ptr<scalar_t>(), v_conics.data_ptr<scalar_t>(), v_opac.data_ptr<scalar_t>(),
        v_values.data_ptr<scalar_t>());
    });
  });
  return {v_means2d, v_conics, v_opac, v_values};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
#if defined(__GLIBC__)
  // Keep large buffers in the heap instead of fresh mmap pages per call: every render otherwise
  // page-faults its output and gradient buffers in again (measured: a large share of a render).
  mallopt(M_MMAP_THRESHOLD, 512 << 20);
  mallopt(M_TRIM_THRESHOLD, 1024 << 20);
#endif
  m.def("project_forward", &project_forward, "EWA projection of 3D Gaussians (forward)");
  m.def("project_backward", &project_backward, "EWA projection of 3D Gaussians (backward)");
  m.def("composite_forward", &composite_forward, "tile binning, depth sort, alpha compositing (forward)");
  m.def("composite_backward", &composite_backward, "alpha compositing (backward)");
}
