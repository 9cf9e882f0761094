// A YARP 3.5 C++ peer built from the code `yarpidl_thrift` generates for proto/careful.thrift
// (tests/it/thrift_cpp.rs compiles it against the pip YARP headers and static libraries).
//
//   thrift_peer read PORT N      open PORT, print "ready", then read N Predictions (one line each)
//   thrift_peer call TARGET      call every CarefulService method on TARGET with the generated client
//   thrift_peer vectors DIR      write the bytes the generated Prediction::write produces (and YARP
//                                Bottles for the RPC replies) into DIR: proto/vectors/
//
// Lines are meant for a program to read: numbers as %.17g (round-trip exact), the reason last.

#include <careful/CarefulService.h>
#include <careful/Prediction.h>

#include <yarp/os/Bottle.h>
#include <yarp/os/BufferedPort.h>
#include <yarp/os/DummyConnector.h>
#include <yarp/os/Network.h>
#include <yarp/os/Port.h>
#include <yarp/os/Stamp.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

namespace {

void print(const careful::Prediction& p, const yarp::os::Stamp& s)
{
    std::printf("prediction %d %d %d %d %.17g %.17g %d %d %.17g %.17g %.17g %.17g %.17g %d %.17g %.17g "
                "task %d envelope %d %.17g reason:%s\n",
                p.trial, p.protocol_trial, static_cast<int>(p.source), static_cast<int>(p.stage),
                p.p_careful, p.p_heavy, p.careful ? 1 : 0, p.heavy ? 1 : 0, p.confidence, p.key_press,
                p.transport_start, p.transport_end, p.last_sample, p.frames, p.latency_ms,
                p.inference_ms, static_cast<int>(p.task), s.isValid() ? s.getCount() : -1,
                s.isValid() ? s.getTime() : -1.0, p.reason.c_str());
    std::fflush(stdout);
}

int read(const char* name, int n)
{
    // A BufferedPort keeps each message's envelope with it (a plain Port's getEnvelope can
    // already hold the next message's); strict: none dropped.
    yarp::os::BufferedPort<careful::Prediction> port;
    port.setStrict(true);
    if (!port.open(name)) {
        std::printf("peer error: cannot open %s\n", name);
        std::fflush(stdout);
        return 1;
    }
    std::printf("ready\n");
    std::fflush(stdout);
    for (int i = 0; i < n; i++) {
        // A message the generated reader refuses is not delivered: the test then sees no line.
        careful::Prediction* p = port.read(true);
        if (p == nullptr) {
            std::printf("undecodable\n");
            std::fflush(stdout);
            continue;
        }
        yarp::os::Stamp s;
        port.getEnvelope(s);
        print(*p, s);
    }
    port.close();
    return 0;
}

int call(const char* target)
{
    yarp::os::Port port;
    if (!port.open("/thrift_peer/client")) {
        std::printf("peer error: cannot open /thrift_peer/client\n");
        std::fflush(stdout);
        return 1;
    }
    careful::CarefulService service;
    if (!service.yarp().attachAsClient(port)) {
        std::printf("peer error: cannot attach the client\n");
        std::fflush(stdout);
        return 1;
    }
    if (!yarp::os::Network::connect(port.getName(), target)) {
        std::printf("peer error: cannot connect to %s\n", target);
        std::fflush(stdout);
        return 1;
    }
    std::vector<std::string> status = service.get_status();
    std::printf("get_status %zu\n", status.size());
    for (const auto& l : status) {
        std::printf("  %s\n", l.c_str());
    }
    std::vector<std::string> models = service.get_models();
    std::printf("get_models %zu\n", models.size());
    for (const auto& l : models) {
        std::printf("  %s\n", l.c_str());
    }
    std::printf("reset %d\n", service.reset() ? 1 : 0);
    std::printf("quit %d\n", service.quit() ? 1 : 0);
    std::fflush(stdout);
    port.close();
    return 0;
}

bool save(const std::string& path, const std::string& bytes)
{
    std::ofstream f(path, std::ios::binary);
    f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    return static_cast<bool>(f);
}

// The bytes a PortWriter puts on a (binary) connection.
std::string bytes_of(const yarp::os::PortWriter& w)
{
    yarp::os::DummyConnector con;
    w.write(con.getWriter());
    yarp::os::ConnectionReader& r = con.getReader();
    std::string out(r.getSize(), '\0');
    r.expectBlock(&out[0], out.size());
    return out;
}

int vectors(const std::string& dir)
{
    careful::Prediction partial;
    partial.trial = 3;
    partial.protocol_trial = 19;
    partial.source = careful::MOCAP;
    partial.stage = careful::PARTIAL;
    partial.p_careful = 0.93;
    partial.p_heavy = 0.12;
    partial.careful = true;
    partial.heavy = false;
    partial.confidence = 0.93;
    partial.key_press = 1700000012.5;
    partial.transport_start = 1700000013.125;
    partial.transport_end = -1;
    partial.last_sample = 1700000013.5;
    partial.frames = 9;
    partial.latency_ms = 4.25;
    partial.inference_ms = 1.5;
    partial.reason = "";
    partial.task = careful::BOTH;

    // A MoCap early answer for weight (the values of src/service/wire.rs's early_heavy_answer).
    careful::Prediction early = partial;
    early.stage = careful::EARLY;
    early.p_careful = 0.6;
    early.p_heavy = 0.04;
    early.careful = true;
    early.heavy = false;
    early.confidence = 0.96;
    early.task = careful::HEAVY;

    careful::Prediction fused;
    fused.trial = 0;
    fused.protocol_trial = -1;
    fused.source = careful::FUSED;
    fused.stage = careful::FINAL;
    fused.p_careful = 0.25;
    fused.p_heavy = 0.75;
    fused.careful = false;
    fused.heavy = true;
    fused.confidence = 0.75;
    fused.key_press = 100.0;
    fused.transport_start = 101.0;
    fused.transport_end = 102.5;
    fused.last_sample = 102.5;
    fused.frames = 31;
    fused.latency_ms = 12.0;
    fused.inference_ms = 7.75;
    fused.reason = "";
    fused.task = careful::BOTH;

    careful::Prediction skipped;
    skipped.trial = 7;
    skipped.protocol_trial = 23;
    skipped.source = careful::FLOW;
    skipped.stage = careful::SKIPPED;
    skipped.p_careful = -1;
    skipped.p_heavy = -1;
    skipped.careful = false;
    skipped.heavy = false;
    skipped.confidence = -1;
    skipped.key_press = 12.0;
    skipped.transport_start = -1;
    skipped.transport_end = -1;
    skipped.last_sample = -1;
    skipped.frames = 0;
    skipped.latency_ms = 0.5;
    skipped.inference_ms = 0;
    skipped.reason = "no movement: the hand never left rest";
    skipped.task = careful::BOTH;

    bool ok = save(dir + "/prediction_partial.bin", bytes_of(partial))
           && save(dir + "/prediction_fused_final.bin", bytes_of(fused))
           && save(dir + "/prediction_skipped.bin", bytes_of(skipped))
           && save(dir + "/prediction_early_heavy.bin", bytes_of(early));

    // The RPC replies, as YARP's own Bottle writes them from their text form.
    const char* replies[][2] = {
        {"rpc_help.bin",
         "[many] (\"*** Available commands:\" get_status get_models reset quit status models help)"},
        {"rpc_help_reset.bin",
         "[many] (\"bool reset()\" "
         "\"Starts over as if just started: the aligners, the trial count (key presses count\" "
         "\"from 0 again), the paths, the answers and this run's counters; the ports and\" "
         "\"their connections stay. A trial under way is answered skipped. Replies [ok].\")"},
        {"rpc_ok.bin", "[ok]"},
        {"rpc_bye.bin", "[bye]"},
        {"rpc_get_models.bin", "(\"careful mocap lstm\" \"heavy mocap svm\")"},
        {"rpc_models.bin", "[many] \"careful mocap lstm\" \"heavy mocap svm\""},
        {"rpc_unknown.bin",
         "[fail] \"unknown command \\\"jump\\\"; the commands are: get_status, get_models, reset, quit, "
         "status, models, help (type `help NAME` for one)\""},
    };
    for (const auto& r : replies) {
        yarp::os::Bottle b;
        b.fromString(r[1]);
        ok = ok && save(dir + "/" + r[0], bytes_of(b));
    }
    return ok ? 0 : 1;
}

} // namespace

int main(int argc, char* argv[])
{
    if (argc < 3) {
        std::fprintf(stderr, "usage: thrift_peer read PORT N | call TARGET | vectors DIR\n");
        return 2;
    }
    std::string mode = argv[1];
    if (mode == "vectors") {
        // Needs no network.
        return vectors(argv[2]);
    }
    yarp::os::Network yarp;
    if (mode == "read" && argc == 4) {
        return read(argv[2], std::atoi(argv[3]));
    }
    if (mode == "call") {
        return call(argv[2]);
    }
    return 2;
}
