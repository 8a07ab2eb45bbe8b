// Example: the estimator inside a ros2_control-style hardware interface.
//
// The lifecycle follows ros2_control's SystemInterface (on_configure / on_activate / read /
// write / on_cleanup) without depending on ROS: on_configure opens the weights file (all
// allocation happens here), on_activate forgets the histories, read() fills the joint state
// from the hardware and runs one estimate (allocation-free, as the real-time read() must be),
// on_cleanup closes the handle.
//
// Usage: ros2_control_read MODEL.safetensors ROWS.csv  (rows "q1,q2,dq1,dq2,tau1,tau2", one per
// control period; the "hardware" here replays them). Prints "status grf" per read(), as
// capi_test does, so the two can be compared.
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "grf_infer.h"

enum class ReturnType { OK, ERROR };
enum class CallbackReturn { SUCCESS, FAILURE };

struct JointSample {
  double q[2], dq[2], tau[2];
};

class LegHardware {
 public:
  CallbackReturn on_configure(const std::string &model, const std::vector<JointSample> &replay) {
    char err[512] = {0};
    estimator_.reset(grf_estimator_open(model.c_str(), err, sizeof err));
    if (!estimator_) {
      std::fprintf(stderr, "on_configure: %s\n", err);
      return CallbackReturn::FAILURE;
    }
    replay_ = replay;
    return CallbackReturn::SUCCESS;
  }

  CallbackReturn on_activate() {
    grf_estimator_reset(estimator_.get());
    tick_ = 0;
    return CallbackReturn::SUCCESS;
  }

  // One control period: read the joints (here: the next replayed sample), then estimate.
  ReturnType read(double /*time_s*/, double /*period_s*/) {
    if (tick_ >= replay_.size()) return ReturnType::ERROR;
    const JointSample &s = replay_[tick_++];
    status_ = grf_estimator_update(estimator_.get(), s.q[0], s.q[1], s.dq[0], s.dq[1], s.tau[0],
                                   s.tau[1], &grf_);
    // A negative status is an estimator fault (bad sample): the controller keeps running and
    // treats the force as unknown (grf_ is NaN then).
    return ReturnType::OK;
  }

  ReturnType write(double /*time_s*/, double /*period_s*/) { return ReturnType::OK; }

  CallbackReturn on_cleanup() {
    estimator_.reset();
    return CallbackReturn::SUCCESS;
  }

  int status() const { return status_; }
  double grf() const { return grf_; }

 private:
  struct Close {
    void operator()(GrfEstimator *e) const { grf_estimator_close(e); }
  };
  std::unique_ptr<GrfEstimator, Close> estimator_;
  std::vector<JointSample> replay_;
  std::size_t tick_ = 0;
  int status_ = GRF_ERR_NULL;
  double grf_ = 0.0;
};

int main(int argc, char **argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: ros2_control_read MODEL.safetensors ROWS.csv\n");
    return 1;
  }
  std::vector<JointSample> replay;
  if (std::FILE *f = std::fopen(argv[2], "r")) {
    char line[1024];
    while (std::fgets(line, sizeof line, f)) {
      JointSample s{};
      if (std::sscanf(line, "%lf,%lf,%lf,%lf,%lf,%lf", &s.q[0], &s.q[1], &s.dq[0], &s.dq[1],
                      &s.tau[0], &s.tau[1]) == 6)
        replay.push_back(s);
    }
    std::fclose(f);
  }
  LegHardware hw;
  if (hw.on_configure(argv[1], replay) != CallbackReturn::SUCCESS) return 1;
  hw.on_activate();
  const double period = 0.001;
  for (std::size_t k = 0; k < replay.size(); ++k) {
    const double t = static_cast<double>(k) * period;
    if (hw.read(t, period) != ReturnType::OK) return 1;
    hw.write(t, period);
    std::printf("%d %.17g\n", hw.status(), hw.grf());
  }
  hw.on_cleanup();
  return 0;
}
