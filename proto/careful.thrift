// careful — what `careful serve` publishes on /careful/prediction:o and answers on /careful/rpc.
//
// Written for YARP 3.5's `yarpidl_thrift --gen yarp`. On the wire a Prediction is one Bottle of
// 18 tagged values in the order below (a plain list, tag 256): i32 as int32, enums as int32,
// bool as the vocab [ok] / [fail], double as float64, string as a length-prefixed string.
// `yarp read /x /careful/prediction:o` prints each as one line, e.g. a partial and a skip
// (floats with 21 significant digits, as YARP prints them):
//   3 19 0 0 0.93000000000000004885 0.119999999999999995559 [ok] [fail] 0.93000000000000004885 1700000012.5 1700000013.125 -1.0 1700000013.5 9 4.25 1.5 "" 2
//   7 23 1 3 -1.0 -1.0 [fail] [fail] -1.0 12.0 -1.0 -1.0 -1.0 0 0.5 0.0 "no movement: the hand never left rest" 2
// Times are seconds on the envelope clock: the clock of the Stamps of the inputs (the
// Optotrak/camera acquisition time), not the service's own clock.
// "Not known" is -1 everywhere (times, probabilities, the protocol trial), never NaN: every real
// time and probability is >= 0, and -1 reads back the same from every reader (YARP 3.5 prints a
// NaN as `nan`, or as `-nan.0` when its sign bit is set, and its text parser reads that as a
// string: a NaN would not survive `yarp read` | `yarp write`).
//
// How a C++ module reads it:
//   yarp::os::BufferedPort<careful::Prediction> in; in.open("/me/prediction:i");
//   yarp::os::Network::connect("/careful/prediction:o", "/me/prediction:i");
//   careful::Prediction* p = in.read();
// The envelope of each message is the Stamp of the newest input the answer used
// (in.getEnvelope(stamp)).

namespace yarp careful

/** Who answers. */
enum Source {
    /** The MoCap path's models (Optotrak hand markers). */
    MOCAP = 0,
    /** The camera path's models (dense optical flow). */
    FLOW = 1,
    /** Both sources' answers, averaged: the fused final after both finals of a trial; fused
        partials (and a fused early answer) while both sources have partials, when the models
        folder has a fusion card for the task. */
    FUSED = 2
}

/** Which task an answer is for. */
enum Task {
    /** Carefulness (an early answer for it). */
    CAREFUL = 0,
    /** Weight (an early answer for it). */
    HEAVY = 1,
    /** Both tasks: every partial, final and skipped answer. */
    BOTH = 2
}

/** Which answer of the trial this is. */
enum Stage {
    /** On the feature frames so far, while the transport goes on (one per 22 Hz frame). */
    PARTIAL = 0,
    /** The first partial of a task whose calibrated confidence reaches its model card's threshold
        for the frames so far (at most once per trial, task and source; `task` says which). */
    EARLY = 1,
    /** On the whole transport (one per trial and source). */
    FINAL = 2,
    /** No final for this trial and source; `reason` says why. */
    SKIPPED = 3
}

/** One answer of the service. */
struct Prediction {
    /** The trial: 0-based count of key presses seen since the start (or the last reset). */
    1: i32 trial;
    /** The trial's number in the experiment protocol (the number of the first press, when the
        service was told it, plus `trial`); -1 when not known. */
    2: i32 protocol_trial;
    /** Who answers. */
    3: Source source;
    /** Which answer. */
    4: Stage stage;
    /** P(careful): the probability that the object needs care, in [0, 1], calibrated on the
        models' validation folds (docs/models.md); -1 when no model for the task is loaded (or the
        answer is skipped). */
    5: double p_careful;
    /** P(heavy): the probability that the object is heavy, in [0, 1], calibrated; -1 likewise. */
    6: double p_heavy;
    /** p_careful >= 0.5 (false when p_careful is -1). */
    7: bool careful;
    /** p_heavy >= 0.5 (false when p_heavy is -1). */
    8: bool heavy;
    /** Confidence of the answer's task, max(p, 1 - p) of its calibrated P, in [0.5, 1]: of
        p_heavy for an early answer for weight (task HEAVY), else of p_careful; -1 when there is
        no answer for that task. */
    9: double confidence;
    /** Time of the trial's key press, s (envelope clock); -1 when not known. */
    10: double key_press;
    /** Start of the transport movement, s (envelope clock), as known when answering; -1 when
        no transport was found (yet). */
    11: double transport_start;
    /** End of the transport movement, s (envelope clock); -1 until the final answer (and when no
        transport was found). */
    12: double transport_end;
    /** Time of the newest feature frame the answer used, s (envelope clock); -1 when none. */
    13: double last_sample;
    /** Feature frames (22 Hz) the answer used. */
    14: i32 frames;
    /** Processing latency, ms: from the arrival (service clock) of the message that let the
        pipeline decide, to the answer being handed to the port. */
    15: double latency_ms;
    /** Of that, the time the models took, ms. */
    16: double inference_ms;
    /** Why the trial was skipped for this source (stage SKIPPED); empty otherwise. */
    17: string reason;
    /** The task an early answer is for (CAREFUL or HEAVY); BOTH for partial, final, skipped. */
    18: Task task;
}

/**
 * The RPC port, /careful/rpc. Calls go out as the generated client writes them (the method name
 * split at `_`, pieces of up to 4 characters as vocabs) and `yarp rpc /careful/rpc` users can type
 * the same words (`get status`, `reset`, …). Besides these calls the port answers the words a
 * person types: `help` ([many] ("*** Available commands:" …), what `yarp rpc` completes from),
 * `status` and `models` as readable lines ([many] "line" …), `quit` / `exit` / `bye`.
 */
service CarefulService {
    /** The service's state, one line per entry: the run (its number, why it began, the runs
        so far), each input stream (messages, rate, late, dropped, duplicated, behind the run,
        undecodable, absences, present, re-timing), what the key presses did, trials, answers
        published, latency, loaded models, the last answer of each source and stage. */
    list<string> get_status();
    /** One line per loaded model: name, task, source, kind, scores. */
    list<string> get_models();
    /** Starts over as if just started (a new run): the aligners, the trial count (key presses
        count from 0 again), the paths, the answers and the run's counters; the ports and their
        connections stay. A trial under way is answered skipped. */
    bool reset();
    /** Closes the ports and stops the service (replies [bye], which reads as true). */
    bool quit();
}
