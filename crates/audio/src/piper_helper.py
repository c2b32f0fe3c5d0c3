"""Botronka's resident Piper: loads the voice once, then speaks a line protocol on stdin/stdout.

Request (one JSON object per line):  {"text": "Hi, who are you?", "wav": "/path/out.wav"}
Answer  (one JSON object per line):  {"ok": true, "duration_s": 1.14, "sample_rate": 22050}
                                 or  {"ok": false, "error": "..."}
The first line written is {"ready": true, "sample_rate": N} once the voice is loaded.
Run by the botronka binary (which embeds this file) with the venv's Python:
    python -u -c <this file> MODEL.onnx THREADS
"""

import json
import sys
import wave


def main():
    model, threads = sys.argv[1], int(sys.argv[2])
    import onnxruntime
    from piper import PiperConfig, PiperVoice

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    with open(model + ".json", encoding="utf-8") as config:
        voice = PiperVoice(
            session=onnxruntime.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"]),
            config=PiperConfig.from_dict(json.load(config)),
        )
    rate = voice.config.sample_rate
    print(json.dumps({"ready": True, "sample_rate": rate}), flush=True)
    for line in sys.stdin:
        try:
            request = json.loads(line)
            text, path = request["text"].strip(), request["wav"]
            if not text:
                raise ValueError("the text is empty")
            with wave.open(path, "wb") as out:
                voice.synthesize_wav(text, out)
            with wave.open(path, "rb") as written:
                duration = written.getnframes() / written.getframerate()
            answer = {"ok": True, "duration_s": duration, "sample_rate": rate}
        except Exception as error:  # every failure is an answer, never the end of the loop
            answer = {"ok": False, "error": f"{type(error).__name__}: {error}"}
        print(json.dumps(answer), flush=True)


main()
