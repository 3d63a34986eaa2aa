// tunnelbot's own binding to libfreenect2 (issue 27): small, and safe where pylibfreenect2 was not.
//
// What it guarantees, and why each matters on a real robot PC:
// * a failed open raises OpenError naming the serial and the reason (never a null device:
//   pylibfreenect2's first call on one segfaulted the process);
// * start/stop/close return libfreenect2's bool, so a caller can check them;
// * waits take a real timeout (libfreenect2 must be built with -DENABLE_CXX11=ON: with the
//   TinyThread build a timed wait blocks forever, so this file refuses to compile against it);
// * every blocking call releases the GIL;
// * frames are copied into numpy arrays with their timestamp and sequence;
// * the packet pipeline is chosen by name (the OpenGL one is refused without a display:
//   libfreenect2 would call exit(-1));
// * libfreenect2's log lines never reach stdout: they are queued here and drained into
//   Python's logging by the caller (drain_log), so no libfreenect2 thread ever takes the GIL.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <libfreenect2/config.h>
#include <libfreenect2/frame_listener_impl.h>
#include <libfreenect2/libfreenect2.hpp>
#include <libfreenect2/logger.h>
#include <libfreenect2/packet_pipeline.h>
#include <libfreenect2/registration.h>

#ifndef LIBFREENECT2_THREADING_STDLIB
#error "libfreenect2 was built without -DENABLE_CXX11=ON: its timed waitForNewFrame would block forever"
#endif

#ifdef TB_REPLAY_COLOR
#include <libfreenect2/rgb_packet_processor.h>  // internal header, installed by scripts/install-kinect.sh
#endif

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <fstream>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

namespace py = pybind11;
namespace fn2 = libfreenect2;

namespace {

// -- logging ---------------------------------------------------------------------------
class QueueLogger : public fn2::Logger {
 public:
  QueueLogger() { level_ = fn2::Logger::Info; }
  void log(Level level, const std::string &message) override {
    std::lock_guard<std::mutex> g(mutex_);
    if (queue_.size() >= 2000) {
      queue_.pop_front();
      ++dropped_;
    }
    queue_.emplace_back(static_cast<int>(level), message);
    if (level == fn2::Logger::Error || level == fn2::Logger::Warning) last_error_ = message;
  }
  void set_level(int level) { level_ = static_cast<Level>(level); }
  std::vector<std::pair<int, std::string>> drain() {
    std::lock_guard<std::mutex> g(mutex_);
    std::vector<std::pair<int, std::string>> out(queue_.begin(), queue_.end());
    queue_.clear();
    if (dropped_) {
      out.emplace_back(static_cast<int>(fn2::Logger::Warning),
                       std::to_string(dropped_) + " libfreenect2 log lines dropped (log not drained)");
      dropped_ = 0;
    }
    return out;
  }
  std::string take_last_error() {
    std::lock_guard<std::mutex> g(mutex_);
    std::string e;
    std::swap(e, last_error_);
    return e;
  }

 private:
  std::mutex mutex_;
  std::deque<std::pair<int, std::string>> queue_;
  std::string last_error_;
  size_t dropped_ = 0;
};

QueueLogger *the_logger() {
  static QueueLogger *logger = new QueueLogger();  // never freed: libfreenect2 threads may log at exit
  return logger;
}

// -- pipelines -------------------------------------------------------------------------
std::vector<std::string> available_pipelines() {
  std::vector<std::string> out;
#ifdef LIBFREENECT2_WITH_CUDA_SUPPORT
  out.push_back("cuda");
#endif
#ifdef LIBFREENECT2_WITH_OPENCL_SUPPORT
  out.push_back("opencl");
#endif
#ifdef LIBFREENECT2_WITH_OPENGL_SUPPORT
  out.push_back("opengl");
#endif
  out.push_back("cpu");
  return out;
}

struct PipelineError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

bool has_display() {
  const char *d = std::getenv("DISPLAY");
  const char *w = std::getenv("WAYLAND_DISPLAY");
  return (d && *d) || (w && *w);
}

// Throws PipelineError unless `name` can be made here; constructs nothing.
void check_pipeline(const std::string &name) {
  std::string have;
  bool built = false;
  for (const auto &p : available_pipelines()) {
    built = built || p == name;
    have += (have.empty() ? "" : ", ") + p;
  }
  if (!built) {
    if (name == "cuda" || name == "opencl" || name == "opengl")
      throw PipelineError("libfreenect2 was built without the " + name + " pipeline (built: " + have + ")");
    throw PipelineError("unknown pipeline " + name + " (built: " + have + ")");
  }
  if (name == "opengl" && !has_display())  // libfreenect2 would call exit(-1)
    throw PipelineError("the opengl pipeline needs a display (DISPLAY is not set); use pipeline=cpu");
}

fn2::PacketPipeline *make_pipeline(const std::string &name) {
  check_pipeline(name);
  if (name == "cpu") return new fn2::CpuPacketPipeline();
#ifdef LIBFREENECT2_WITH_OPENGL_SUPPORT
  if (name == "opengl") return new fn2::OpenGLPacketPipeline();
#endif
#ifdef LIBFREENECT2_WITH_OPENCL_SUPPORT
  if (name == "opencl") return new fn2::OpenCLPacketPipeline();
#endif
#ifdef LIBFREENECT2_WITH_CUDA_SUPPORT
  if (name == "cuda") return new fn2::CudaPacketPipeline();
#endif
  throw PipelineError("unknown pipeline " + name);
}

// -- parameters as dicts ---------------------------------------------------------------
#define TB_IR_FIELDS(X) X(fx) X(fy) X(cx) X(cy) X(k1) X(k2) X(k3) X(p1) X(p2)
#define TB_COLOR_FIELDS(X)                                                                            \
  X(fx) X(fy) X(cx) X(cy) X(shift_d) X(shift_m) X(mx_x3y0) X(mx_x0y3) X(mx_x2y1) X(mx_x1y2) X(mx_x2y0) \
  X(mx_x0y2) X(mx_x1y1) X(mx_x1y0) X(mx_x0y1) X(mx_x0y0) X(my_x3y0) X(my_x0y3) X(my_x2y1) X(my_x1y2)   \
  X(my_x2y0) X(my_x0y2) X(my_x1y1) X(my_x1y0) X(my_x0y1) X(my_x0y0)

py::dict ir_to_dict(const fn2::Freenect2Device::IrCameraParams &p) {
  py::dict d;
#define X(f) d[#f] = p.f;
  TB_IR_FIELDS(X)
#undef X
  return d;
}

py::dict color_to_dict(const fn2::Freenect2Device::ColorCameraParams &p) {
  py::dict d;
#define X(f) d[#f] = p.f;
  TB_COLOR_FIELDS(X)
#undef X
  return d;
}

fn2::Freenect2Device::IrCameraParams ir_from_dict(const py::dict &d) {
  fn2::Freenect2Device::IrCameraParams p{};
#define X(f) \
  if (!d.contains(#f)) throw py::key_error("IR camera parameters lack " #f); \
  p.f = d[#f].cast<float>();
  TB_IR_FIELDS(X)
#undef X
  return p;
}

fn2::Freenect2Device::ColorCameraParams color_from_dict(const py::dict &d) {
  fn2::Freenect2Device::ColorCameraParams p{};
#define X(f) \
  if (!d.contains(#f)) throw py::key_error("color camera parameters lack " #f); \
  p.f = d[#f].cast<float>();
  TB_COLOR_FIELDS(X)
#undef X
  return p;
}

// -- frames ----------------------------------------------------------------------------
py::tuple frame_to_py(const fn2::Frame *f) {
  py::array out;
  if (f->format == fn2::Frame::Float) {
    py::array_t<float> a({static_cast<py::ssize_t>(f->height), static_cast<py::ssize_t>(f->width)});
    std::memcpy(a.mutable_data(), f->data, f->width * f->height * sizeof(float));
    out = a;
  } else {
    py::array_t<uint8_t> a({static_cast<py::ssize_t>(f->height), static_cast<py::ssize_t>(f->width),
                            static_cast<py::ssize_t>(f->bytes_per_pixel)});
    std::memcpy(a.mutable_data(), f->data, f->width * f->height * f->bytes_per_pixel);
    out = a;
  }
  return py::make_tuple(out, f->timestamp, f->sequence, f->status);
}

struct OpenError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// -- context, device -------------------------------------------------------------------
class Context {
 public:
  Context() {
    py::gil_scoped_release r;
    ctx_ = std::make_unique<fn2::Freenect2>();
  }
  std::vector<std::string> enumerate() {
    py::gil_scoped_release r;
    std::vector<std::string> out;
    int n = ctx_->enumerateDevices();
    for (int i = 0; i < n; ++i) out.push_back(ctx_->getDeviceSerialNumber(i));
    return out;
  }
  fn2::Freenect2 &get() { return *ctx_; }
  // libfreenect2 hands back the same device when one context opens a serial twice: we refuse instead
  bool claim(const std::string &serial) { return open_.insert(serial).second; }
  void release(const std::string &serial) { open_.erase(serial); }

 private:
  std::unique_ptr<fn2::Freenect2> ctx_;
  std::set<std::string> open_;
};

class Replay {
 public:
  Replay() : r_(std::make_unique<fn2::Freenect2Replay>()) {}
  fn2::Freenect2Replay &get() { return *r_; }

 private:
  std::unique_ptr<fn2::Freenect2Replay> r_;
};

struct JpegFile {
  std::string path;
  uint32_t timestamp;
  uint32_t sequence;
};

class Device {
 public:
  Device(std::shared_ptr<Context> ctx, std::shared_ptr<Replay> replay, fn2::Freenect2Device *dev,
         std::string serial, std::string pipeline)
      : ctx_(std::move(ctx)), replay_(std::move(replay)), dev_(dev), serial_(std::move(serial)),
        pipeline_(std::move(pipeline)) {}
  ~Device() { close(); }

  const std::string &serial() const { return serial_; }
  const std::string &pipeline() const { return pipeline_; }
  bool is_replay() const { return static_cast<bool>(replay_); }

  std::string firmware() {
    check_open();
    py::gil_scoped_release r;
    return dev_->getFirmwareVersion();
  }

  bool start(bool color, bool depth) {
    check_open();
    if (!color && !depth) throw py::value_error("start: ask for color, depth or both");
    unsigned types = (color ? fn2::Frame::Color : 0) | (depth ? fn2::Frame::Ir | fn2::Frame::Depth : 0);
    if (!listener_ || types != types_) {
      if (started_) throw std::runtime_error("start: already streaming other frame types; stop first");
      listener_ = std::make_shared<fn2::SyncMultiFrameListener>(types);
      types_ = types;
    }
    py::gil_scoped_release r;
    if (started_) return true;
    dev_->setColorFrameListener(color ? listener_.get() : nullptr);
    dev_->setIrAndDepthFrameListener(depth ? listener_.get() : nullptr);
    bool ok = is_replay() ? dev_->start() : dev_->startStreams(color, depth);
    started_ = ok;
    if (ok && is_replay()) start_feeder();
    return ok;
  }

  bool stop() {
    if (!dev_ || !started_) return true;
    py::gil_scoped_release r;
    stop_feeder();
    bool ok = dev_->stop();
    started_ = false;
    return ok;
  }

  bool close() {
    if (!dev_) return true;
    fn2::Freenect2Device *dev = dev_;
    dev_ = nullptr;  // under the GIL: other Python threads now see a closed device
    bool ok;
    {
      py::gil_scoped_release r;
      stop_feeder();
      if (started_) dev->stop();
      started_ = false;
      ok = dev->close();
      delete dev;  // removes itself from its context
    }
    if (ctx_) ctx_->release(serial_);
    listener_.reset();  // a wait still in progress holds its own reference
    return ok;
  }

  // FrameMap as {"color"|"ir"|"depth": (array, timestamp, sequence, status)}, or None on timeout.
  py::object wait(int timeout_ms) {
    check_open();
    if (!listener_) throw std::runtime_error("wait: the device is not started");
    if (timeout_ms < 0) throw py::value_error("wait: timeout must be >= 0 ms");
    fn2::FrameMap frames;
    bool got;
    std::shared_ptr<fn2::SyncMultiFrameListener> listener = listener_;  // alive even if closed meanwhile
    {
      py::gil_scoped_release r;
      got = listener->waitForNewFrame(frames, timeout_ms);
    }
    if (!got) return py::none();
    py::dict out;
    try {
      for (auto &kv : frames) {
        const char *name = kv.first == fn2::Frame::Color ? "color" : kv.first == fn2::Frame::Ir ? "ir" : "depth";
        out[name] = frame_to_py(kv.second);
      }
    } catch (...) {
      listener->release(frames);
      throw;
    }
    listener->release(frames);
    return std::move(out);
  }

  py::dict ir_params() {
    check_open();
    return ir_to_dict(dev_->getIrCameraParams());
  }
  py::dict color_params() {
    check_open();
    return color_to_dict(dev_->getColorCameraParams());
  }
  void set_ir_params(const py::dict &d) {
    check_open();
    auto p = ir_from_dict(d);
    py::gil_scoped_release r;
    dev_->setIrCameraParams(p);
  }
  void set_color_params(const py::dict &d) {
    check_open();
    auto p = color_from_dict(d);
    py::gil_scoped_release r;
    dev_->setColorCameraParams(p);
  }

  // replay only: the JPEG files fed into the pipeline's color processor, one every interval_s
  void set_jpegs(std::vector<JpegFile> files, double interval_s) {
    jpegs_ = std::move(files);
    interval_s_ = interval_s;
  }
  size_t jpegs_fed() const { return fed_.load(); }

 private:
  void check_open() const {
    if (!dev_) throw std::runtime_error("Kinect v2 " + serial_ + " is closed");
  }

  void start_feeder() {
#ifdef TB_REPLAY_COLOR
    if (jpegs_.empty()) return;
    feeding_ = true;
    fed_ = 0;
    fn2::RgbPacketProcessor *proc = replay_pipeline_rgb();
    feeder_ = std::thread([this, proc] {
      // libfreenect2's replay device (at the pinned commit) reads only .depth files; the .jpg
      // ones go here into the same color processor a USB device's stream parser feeds.
      std::vector<unsigned char> *buf = jpeg_buf_;  // members: outlive the processor's last read
      int cur = 0;
      for (const auto &f : jpegs_) {
        if (!feeding_) break;
        std::ifstream in(f.path, std::ios::binary);
        if (!in) {
          the_logger()->log(fn2::Logger::Error, "replay: cannot read " + f.path + ", skipping");
          continue;
        }
        auto wait_ready = [&] {
          while (feeding_ && !proc->ready()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
        };
        wait_ready();  // the processor is done with the buffer fed before the last one
        buf[cur].assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
        fn2::RgbPacket p{};
        p.timestamp = f.timestamp;
        p.sequence = f.sequence;
        p.jpeg_buffer = buf[cur].data();
        p.jpeg_buffer_length = buf[cur].size();
        p.exposure = p.gain = p.gamma = 1.0f;
        if (!feeding_) break;
        proc->process(p);
        ++fed_;
        cur ^= 1;
        auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(interval_s_);
        while (feeding_ && std::chrono::steady_clock::now() < until)
          std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
    });
#endif
  }
  void stop_feeder() {
    feeding_ = false;
    if (feeder_.joinable()) feeder_.join();
  }
#ifdef TB_REPLAY_COLOR
  fn2::RgbPacketProcessor *replay_pipeline_rgb();
#endif

 public:
  const fn2::PacketPipeline *replay_pipeline = nullptr;  // set for replay devices

 private:
  std::shared_ptr<Context> ctx_;
  std::shared_ptr<Replay> replay_;
  fn2::Freenect2Device *dev_;
  std::string serial_, pipeline_;
  std::shared_ptr<fn2::SyncMultiFrameListener> listener_;
  unsigned types_ = 0;
  bool started_ = false;
  std::vector<JpegFile> jpegs_;
  double interval_s_ = 0.0;
  std::thread feeder_;
  std::vector<unsigned char> jpeg_buf_[2];
  std::atomic<bool> feeding_{false};
  std::atomic<size_t> fed_{0};
};

#ifdef TB_REPLAY_COLOR
fn2::RgbPacketProcessor *Device::replay_pipeline_rgb() { return replay_pipeline->getRgbPacketProcessor(); }
#endif

std::unique_ptr<Device> open_device(std::shared_ptr<Context> ctx, const std::string &serial,
                                    const std::string &pipeline) {
  check_pipeline(pipeline);
  if (!ctx->claim(serial)) throw OpenError("Kinect v2 " + serial + ": already open in this process");
  struct Unclaim {  // released again unless the open succeeds
    std::shared_ptr<Context> c;
    std::string s;
    bool keep = false;
    ~Unclaim() { if (!keep) c->release(s); }
  } unclaim{ctx, serial};
  fn2::PacketPipeline *pp = make_pipeline(pipeline);  // owned by libfreenect2 from here, even on failure
  fn2::Freenect2Device *dev;
  std::string err;
  {
    py::gil_scoped_release r;
    the_logger()->take_last_error();
    int n = ctx->get().enumerateDevices();
    bool listed = false;
    std::string found;
    for (int i = 0; i < n; ++i) {
      std::string s = ctx->get().getDeviceSerialNumber(i);
      listed = listed || s == serial;
      found += (found.empty() ? "" : ", ") + s;
    }
    if (!listed) {
      delete pp;
      throw OpenError("Kinect v2 " + serial + ": not connected (libfreenect2 found " +
                      (n ? found : std::string("no Kinect v2")) + ")");
    }
    dev = ctx->get().openDevice(serial, pp);
    if (!dev) err = the_logger()->take_last_error();
  }
  if (!dev) {
    if (err.find("BUSY") != std::string::npos || err.find("ACCESS") != std::string::npos)
      err += " (is another program using it, or are the udev rules missing?)";
    throw OpenError("Kinect v2 " + serial + ": libfreenect2 could not open it: " +
                    (err.empty() ? std::string("no reason given") : err));
  }
  unclaim.keep = true;
  return std::make_unique<Device>(ctx, nullptr, dev, serial, pipeline);
}

std::unique_ptr<Device> open_replay(std::vector<std::string> depth_files, std::vector<JpegFile> jpegs,
                                    const std::string &pipeline, double interval_s) {
#ifndef TB_REPLAY_COLOR
  if (!jpegs.empty())
    throw std::runtime_error("this _freenect2 was built without libfreenect2's internal headers: no JPEG replay");
#endif
  auto replay = std::make_shared<Replay>();
  fn2::PacketPipeline *pp = make_pipeline(pipeline);
  fn2::Freenect2Device *dev;
  {
    py::gil_scoped_release r;
    dev = replay->get().openDevice(depth_files, pp);
  }
  if (!dev) throw OpenError("replay: libfreenect2 could not open a replay device: " + the_logger()->take_last_error());
  auto d = std::make_unique<Device>(nullptr, replay, dev, dev->getSerialNumber(), pipeline);
  d->replay_pipeline = pp;
  d->set_jpegs(std::move(jpegs), interval_s);
  return d;
}

// -- registration ----------------------------------------------------------------------
class PyRegistration {
 public:
  PyRegistration(const py::dict &ir, const py::dict &color)
      : reg_(std::make_unique<fn2::Registration>(ir_from_dict(ir), color_from_dict(color))) {}

  static const float *depth_ptr(const py::array_t<float, py::array::c_style | py::array::forcecast> &d) {
    if (d.ndim() != 2 || d.shape(0) != 424 || d.shape(1) != 512)
      throw py::value_error("depth must be a 424x512 float32 image (mm)");
    return d.data();
  }

  py::array_t<float> undistort(const py::array_t<float, py::array::c_style | py::array::forcecast> &depth) {
    const float *src = depth_ptr(depth);
    py::array_t<float> out({424, 512});
    fn2::Frame din(512, 424, 4, reinterpret_cast<unsigned char *>(const_cast<float *>(src)));
    fn2::Frame dout(512, 424, 4, reinterpret_cast<unsigned char *>(out.mutable_data()));
    {
      py::gil_scoped_release r;
      reg_->undistortDepth(&din, &dout);
    }
    return out;
  }

  // (undistorted, registered BGRX, bigdepth (1082x1920, a row of padding above and below), color_depth_map)
  py::tuple apply(const py::array_t<uint8_t, py::array::c_style | py::array::forcecast> &color,
                  const py::array_t<float, py::array::c_style | py::array::forcecast> &depth, bool enable_filter) {
    const float *src = depth_ptr(depth);
    if (color.ndim() != 3 || color.shape(0) != 1080 || color.shape(1) != 1920 || color.shape(2) != 4)
      throw py::value_error("color must be a 1080x1920x4 uint8 BGRX image");
    py::array_t<float> und({424, 512});
    py::array_t<uint8_t> reg({424, 512, 4});
    py::array_t<float> big({1082, 1920});
    py::array_t<int32_t> map({424, 512});
    fn2::Frame fc(1920, 1080, 4, const_cast<unsigned char *>(color.data()));
    fn2::Frame fd(512, 424, 4, reinterpret_cast<unsigned char *>(const_cast<float *>(src)));
    fn2::Frame fu(512, 424, 4, reinterpret_cast<unsigned char *>(und.mutable_data()));
    fn2::Frame fr(512, 424, 4, reg.mutable_data());
    fn2::Frame fb(1920, 1082, 4, reinterpret_cast<unsigned char *>(big.mutable_data()));
    int *m = map.mutable_data();
    {
      py::gil_scoped_release r;
      reg_->apply(&fc, &fd, &fu, &fr, enable_filter, &fb, m);
    }
    return py::make_tuple(und, reg, big, map);
  }

  // libfreenect2's per-point mapping of undistorted depth pixels (dx, dy) at depth dz (mm) to color (cx, cy)
  py::tuple map_points(const py::array_t<int, py::array::c_style | py::array::forcecast> &dx,
                       const py::array_t<int, py::array::c_style | py::array::forcecast> &dy,
                       const py::array_t<float, py::array::c_style | py::array::forcecast> &dz) {
    py::ssize_t n = dx.size();
    if (dy.size() != n || dz.size() != n) throw py::value_error("map_points: dx, dy, dz differ in size");
    py::array_t<float> cx(n), cy(n);
    const int *x = dx.data();
    const int *y = dy.data();
    const float *z = dz.data();
    float *ox = cx.mutable_data();
    float *oy = cy.mutable_data();
    for (py::ssize_t i = 0; i < n; ++i) {
      if (x[i] < 0 || x[i] >= 512 || y[i] < 0 || y[i] >= 424) throw py::index_error("map_points: pixel outside 512x424");
      reg_->apply(x[i], y[i], z[i], ox[i], oy[i]);
    }
    return py::make_tuple(cx, cy);
  }

 private:
  std::unique_ptr<fn2::Registration> reg_;
};

}  // namespace

PYBIND11_MODULE(_freenect2, m) {
  m.doc() = "tunnelbot's binding to libfreenect2 (see drivers/_freenect2_src/_freenect2.cpp)";
  fn2::setGlobalLogger(the_logger());  // before anything can log to stdout
  m.attr("LIBFREENECT2_VERSION") = LIBFREENECT2_VERSION;
  m.attr("REPLAY_COLOR") =
#ifdef TB_REPLAY_COLOR
      true;
#else
      false;
#endif
  static py::exception<OpenError> open_error(m, "OpenError", PyExc_RuntimeError);
  static py::exception<PipelineError> pipeline_error(m, "PipelineError", PyExc_ValueError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const OpenError &e) {
      py::set_error(open_error, e.what());
    } catch (const PipelineError &e) {
      py::set_error(pipeline_error, e.what());
    }
  });

  m.def("available_pipelines", &available_pipelines, "The packet pipelines this libfreenect2 was built with.");
  m.def("check_pipeline", &check_pipeline, py::arg("name"),
        "Raise PipelineError unless this build can make the named pipeline here (constructs nothing).");
  m.def("drain_log", [] { return the_logger()->drain(); }, "libfreenect2 log lines since the last call: [(level, text)].");
  m.def("set_log_level", [](int level) { the_logger()->set_level(level); }, "0 none .. 4 debug.");

  py::class_<Context, std::shared_ptr<Context>>(m, "Context")
      .def(py::init<>())
      .def("enumerate", &Context::enumerate, "Serial numbers of the connected Kinect v2s.");

  py::class_<Device>(m, "Device")
      .def_property_readonly("serial", &Device::serial)
      .def_property_readonly("pipeline", &Device::pipeline)
      .def_property_readonly("is_replay", &Device::is_replay)
      .def_property_readonly("jpegs_fed", &Device::jpegs_fed)
      .def("firmware", &Device::firmware)
      .def("start", &Device::start, py::arg("color") = true, py::arg("depth") = true)
      .def("stop", &Device::stop)
      .def("close", &Device::close)
      .def("wait", &Device::wait, py::arg("timeout_ms"))
      .def("ir_params", &Device::ir_params)
      .def("color_params", &Device::color_params)
      .def("set_ir_params", &Device::set_ir_params)
      .def("set_color_params", &Device::set_color_params);

  m.def("open_device", &open_device, py::arg("context"), py::arg("serial"), py::arg("pipeline") = "cpu",
        "Open a Kinect v2 by serial, or raise OpenError naming it and the reason.");
  m.def(
      "open_replay",
      [](std::vector<std::string> depth_files, std::vector<std::tuple<std::string, uint32_t, uint32_t>> jpegs,
         const std::string &pipeline, double interval_s) {
        std::vector<JpegFile> js;
        for (auto &t : jpegs) js.push_back({std::get<0>(t), std::get<1>(t), std::get<2>(t)});
        return open_replay(std::move(depth_files), std::move(js), pipeline, interval_s);
      },
      py::arg("depth_files"), py::arg("jpegs"), py::arg("pipeline") = "cpu", py::arg("interval_s") = 0.0,
      "A libfreenect2 Freenect2Replay device; jpegs = [(path, timestamp, sequence)].");

  py::class_<PyRegistration>(m, "Registration")
      .def(py::init<const py::dict &, const py::dict &>(), py::arg("ir"), py::arg("color"))
      .def("undistort", &PyRegistration::undistort, py::arg("depth"))
      .def("apply", &PyRegistration::apply, py::arg("color"), py::arg("depth"), py::arg("enable_filter") = true)
      .def("map_points", &PyRegistration::map_points, py::arg("dx"), py::arg("dy"), py::arg("dz"));
}
