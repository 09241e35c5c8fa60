// One closed-loop IBVS iteration with ViSP 3.5.0, timed: the same case and calls as ViSP's
// tutorial-ibvs-4pts (vpPoint::track, vpFeatureBuilder::create, vpServo::computeControlLaw,
// vpSimulatorCamera::setVelocity), which benchmarks/speed.py times in ibvs-gym side by side.
//
// Build: benchmarks/visp_cpp.py does it when libvisp-dev is installed (Debian: apt-get install libvisp-dev):
//   c++ -O2 ibvs_loop.cpp -o build/ibvs_loop $(pkg-config --cflags --libs visp)
// Run: `ibvs_loop ITERATIONS REPEATS` prints the best seconds per iteration over the repeats;
// `ibvs_loop trace K` prints the twists of the first K iterations (tests/test_visp_cpp.py compares them
// with ibvs-gym's loop).
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpMath.h>
#include <visp3/core/vpPoint.h>
#include <visp3/robot/vpSimulatorCamera.h>
#include <visp3/visual_features/vpFeatureBuilder.h>
#include <visp3/visual_features/vpFeaturePoint.h>
#include <visp3/vs/vpServo.h>

namespace {

struct Loop {
  // (parentheses: braces would pick the constructor from an initializer list of 12 or 16 elements)
  vpHomogeneousMatrix cdMo = vpHomogeneousMatrix(0, 0, 0.75, 0, 0, 0);
  vpHomogeneousMatrix cMo = vpHomogeneousMatrix(0.15, -0.1, 1., vpMath::rad(10), vpMath::rad(-10), vpMath::rad(50));
  vpPoint point[4];
  vpFeaturePoint p[4], pd[4];
  vpServo task;
  vpSimulatorCamera robot;
  vpHomogeneousMatrix wMo;

  Loop() {
    point[0].setWorldCoordinates(-0.1, -0.1, 0);
    point[1].setWorldCoordinates(0.1, -0.1, 0);
    point[2].setWorldCoordinates(0.1, 0.1, 0);
    point[3].setWorldCoordinates(-0.1, 0.1, 0);
    task.setServo(vpServo::EYEINHAND_CAMERA);
    task.setInteractionMatrixType(vpServo::CURRENT);
    task.setLambda(0.5);
    for (unsigned int i = 0; i < 4; i++) {
      point[i].track(cdMo);
      vpFeatureBuilder::create(pd[i], point[i]);
      point[i].track(cMo);
      vpFeatureBuilder::create(p[i], point[i]);
      task.addFeature(p[i], pd[i]);
    }
    robot.setSamplingTime(0.040);
    vpHomogeneousMatrix wMc;
    robot.getPosition(wMc);
    wMo = wMc * cMo;
  }

  vpColVector step() {
    vpHomogeneousMatrix wMc;
    robot.getPosition(wMc);
    cMo = wMc.inverse() * wMo;
    for (unsigned int i = 0; i < 4; i++) {
      point[i].track(cMo);
      vpFeatureBuilder::create(p[i], point[i]);
    }
    vpColVector v = task.computeControlLaw();
    robot.setVelocity(vpRobot::CAMERA_FRAME, v);
    return v;
  }
};

}  // namespace

int main(int argc, char **argv) {
  if (argc == 3 && std::string(argv[1]) == "trace") {
    // trace K: the twists of the first K iterations, one per line, for the side-by-side test
    const long k_max = std::atol(argv[2]);
    Loop loop;
    for (long k = 0; k < k_max; k++) {
      vpColVector v = loop.step();
      for (unsigned int j = 0; j < 6; j++) std::printf(j ? " %.17g" : "%.17g", v[j]);
      std::printf("\n");
    }
    return 0;
  }
  const long iterations = argc > 1 ? std::atol(argv[1]) : 3000;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 5;
  if (iterations < 1 || repeats < 1) {
    std::fprintf(stderr, "usage: ibvs_loop [ITERATIONS>=1 [REPEATS>=1]] | ibvs_loop trace K\n");
    return 2;
  }
  double best = 1e300;
  for (int r = 0; r < repeats; r++) {
    Loop loop;  // a fresh servo each repeat, as speed.py makes a fresh step function
    loop.step();  // warm-up, as speed.py's
    auto t0 = std::chrono::steady_clock::now();
    for (long k = 0; k < iterations; k++) loop.step();
    std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t0;
    if (dt.count() / iterations < best) best = dt.count() / iterations;
  }
  std::printf("%.9g\n", best);
  return 0;
}
