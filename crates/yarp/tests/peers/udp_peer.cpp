// A real YARP 3.5 C++ image peer, linked against the pip build's static libraries, for the udp
// interop tests (tests/it/interop_udp.rs) and the C++ column of the throughput bench
// (benches/yarp_throughput.rs). Both build it with tests/it/common/cpp_peer.rs, as:
//
//   g++ -std=c++17 -O2 udp_peer.cpp -I $YARP/include -o udp_peer -Wl,--start-group
//       $YARP/lib/libYARP_os.a $YARP/lib/libYARP_init.a $YARP/lib/libYARP_sig.a
//       $YARP/lib/libYARP_priv_hmac.a -Wl,--end-group -lACE -lpthread -ldl
//
//   udp_peer send --name /p/w --to /r --carrier udp --n N [--width W --height H]
//       connects to /r, then writes N rgb images as fast as YARP lets it (writeStrict; drawing
//       each costs about 0.2 ms, included), image k stamped Stamp(k, now) and drawn as r = (x + k) % 256, g = y % 256, b = (x * y + k) % 256;
//       prints "sent N in SECONDS"
//   udp_peer recv --name /p/r --n N [--idle SECONDS]
//       prints "ready", then reads images (strict: every one that arrives is kept) until N have
//       come or none for --idle seconds (default 3) after the first; checks every pixel of each
//       against the pattern; prints
//       "received R of N bad B first F last L seconds S" (S: first arrival to last)
#include <yarp/os/BufferedPort.h>
#include <yarp/os/Network.h>
#include <yarp/os/Stamp.h>
#include <yarp/os/Time.h>
#include <yarp/sig/Image.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <string>
#include <thread>

using yarp::sig::ImageOf;
using yarp::sig::PixelRgb;

static std::map<std::string, std::string> parse(int argc, char** argv)
{
    std::map<std::string, std::string> a;
    for (int i = 2; i + 1 < argc; i += 2) {
        a[argv[i]] = argv[i + 1];
    }
    return a;
}

static std::string get(std::map<std::string, std::string>& a, const char* k, const char* dflt)
{
    auto it = a.find(k);
    return it == a.end() ? std::string(dflt) : it->second;
}

// Patterns repeat every 8 counts, so a writer can hold them all ready.
static void draw(ImageOf<PixelRgb>& img, int count)
{
    int k = count % 8;
    for (size_t y = 0; y < img.height(); y++) {
        for (size_t x = 0; x < img.width(); x++) {
            PixelRgb& p = img.pixel(x, y);
            p.r = (x + k) % 256;
            p.g = y % 256;
            p.b = (x * y + k) % 256;
        }
    }
}

static bool matches(ImageOf<PixelRgb>& img, int count)
{
    int k = count % 8;
    for (size_t y = 0; y < img.height(); y++) {
        for (size_t x = 0; x < img.width(); x++) {
            PixelRgb& p = img.pixel(x, y);
            if (p.r != (x + k) % 256 || p.g != y % 256 || p.b != (x * y + k) % 256) {
                return false;
            }
        }
    }
    return true;
}

static int send(std::map<std::string, std::string>& a)
{
    std::string name = get(a, "--name", "/udp_peer/w");
    std::string to = get(a, "--to", "");
    std::string carrier = get(a, "--carrier", "udp");
    int n = std::atoi(get(a, "--n", "100").c_str());
    int w = std::atoi(get(a, "--width", "320").c_str());
    int h = std::atoi(get(a, "--height", "240").c_str());
    yarp::os::BufferedPort<ImageOf<PixelRgb>> port;
    if (!port.open(name)) {
        return 2;
    }
    if (!yarp::os::Network::connect(name, to, carrier)) {
        std::fprintf(stderr, "connect %s -> %s (%s) failed\n", name.c_str(), to.c_str(), carrier.c_str());
        return 2;
    }
    double deadline = yarp::os::Time::now() + 20;
    while (port.getOutputCount() < 1 && yarp::os::Time::now() < deadline) {
        yarp::os::Time::delay(0.01);
    }
    double start = yarp::os::Time::now();
    for (int k = 0; k < n; k++) {
        ImageOf<PixelRgb>& img = port.prepare();
        img.resize(w, h);
        draw(img, k);
        yarp::os::Stamp stamp(k, yarp::os::Time::now());
        port.setEnvelope(stamp);
        port.writeStrict();
    }
    port.waitForWrite();
    double took = yarp::os::Time::now() - start;
    std::printf("sent %d in %.6f\n", n, took);
    std::fflush(stdout);
    yarp::os::Time::delay(0.5);
    port.close();
    return 0;
}

static int recv(std::map<std::string, std::string>& a)
{
    std::string name = get(a, "--name", "/udp_peer/r");
    int n = std::atoi(get(a, "--n", "100").c_str());
    double idle = std::atof(get(a, "--idle", "3").c_str());
    yarp::os::BufferedPort<ImageOf<PixelRgb>> port;
    port.setStrict(true);
    if (!port.open(name)) {
        return 2;
    }
    std::printf("ready\n");
    std::fflush(stdout);
    std::atomic<double> last{0};
    std::atomic<bool> done{false};
    std::thread watchdog([&] {
        double begun = yarp::os::Time::now();
        while (!done) {
            yarp::os::Time::delay(0.05);
            double now = yarp::os::Time::now();
            double l = last;
            if ((l > 0 && now - l > idle) || (l == 0 && now - begun > 60)) {
                port.interrupt();
                return;
            }
        }
    });
    int received = 0;
    int bad = 0;
    int first = -1;
    int lastCount = -1;
    double t0 = 0;
    double t1 = 0;
    while (received < n) {
        ImageOf<PixelRgb>* img = port.read(true);
        if (img == nullptr) {
            break;
        }
        double now = yarp::os::Time::now();
        yarp::os::Stamp st;
        port.getEnvelope(st);
        if (received == 0) {
            t0 = now;
            first = st.getCount();
        }
        t1 = now;
        last = now;
        lastCount = st.getCount();
        received++;
        // Checking every pixel costs the reader time; on a fast writer that is part of the
        // test: a reader that must also work.
        if (!matches(*img, st.getCount())) {
            bad++;
        }
    }
    done = true;
    watchdog.join();
    std::printf("received %d of %d bad %d first %d last %d seconds %.6f\n", received, n, bad, first, lastCount, t1 - t0);
    std::fflush(stdout);
    port.close();
    return 0;
}

int main(int argc, char** argv)
{
    if (argc < 2) {
        std::fprintf(stderr, "usage: udp_peer send|recv --name NAME ...\n");
        return 2;
    }
    yarp::os::Network yarp;
    std::string role = argv[1];
    auto a = parse(argc, argv);
    if (role == "send") {
        return send(a);
    }
    if (role == "recv") {
        return recv(a);
    }
    std::fprintf(stderr, "unknown role %s\n", role.c_str());
    return 2;
}
