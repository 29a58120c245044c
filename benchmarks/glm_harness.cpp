// GLM C++ reference throughput for benchmarks/run.py: glm::simplex over an N x N pixel grid, one thread.
// usage: glm_harness MODE N FREQ REPS   (MODE 2 = vec2 field, 3 = z-slice of vec3)
// prints one line per timed pass: seconds (after one untimed warm-up pass), then the checksum.
#include <glm/gtc/noise.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

static double pass(int mode, int n, float f, std::vector<float>& out) {
    auto t0 = std::chrono::steady_clock::now();
    for (int r = 0; r < n; ++r) {
        float y = r * f;
        float* row = out.data() + static_cast<size_t>(r) * n;
        if (mode == 2) {
            for (int c = 0; c < n; ++c) row[c] = glm::simplex(glm::vec2(c * f, y));
        } else {
            for (int c = 0; c < n; ++c) row[c] = glm::simplex(glm::vec3(c * f, y, 0.37f));
        }
    }
    auto t1 = std::chrono::steady_clock::now();
    return std::chrono::duration<double>(t1 - t0).count();
}

int main(int argc, char** argv) {
    if (argc != 5) { std::fprintf(stderr, "usage: %s MODE N FREQ REPS\n", argv[0]); return 2; }
    int mode = std::atoi(argv[1]), n = std::atoi(argv[2]), reps = std::atoi(argv[4]);
    float f = static_cast<float>(std::atof(argv[3]));
    std::vector<float> out(static_cast<size_t>(n) * n);
    pass(mode, n, f, out);  // warm-up
    double sum = 0;
    for (int k = 0; k < reps; ++k) {
        std::printf("%.9f\n", pass(mode, n, f, out));
        for (float v : out) sum += v;
    }
    std::printf("checksum %.6f\n", sum);
    return 0;
}
