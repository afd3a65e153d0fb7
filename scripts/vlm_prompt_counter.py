#!/usr/bin/env python3
"""TEST DOUBLE of a chat-completions VLM server that measures one thing: what each prompt costs in tokens.

It answers every screening with a flag (RISK: 8) and every judge call with "ok", so every window reaches the judge
and no repair changes the conversation: the arms' conversations differ only in what their context puts in the
prompt (lessons, the 1-shot example). It reports `usage.prompt_tokens` counted from the request itself, by a
stated rule, instead of a scripted number:
  - an image: Qwen2.5-VL's, (H/28) x (W/28) tokens for the image resized to multiples of 28 px (at least 4 x 4
    patches), plus 2 for its start and end markers; the size is read from the JPEG's or PNG's header;
  - text: one token per 4 bytes of UTF-8, rounded up (an approximation of a BPE tokenizer on English).
It says nothing of success: its verdicts are fixed. Standard library only; 127.0.0.1 only.

  scripts/vlm_prompt_counter.py --port 8000
"""
import argparse
import base64
import json
import math
import struct
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


def image_size(data: bytes):
    """(width, height) of a JPEG (its first SOF marker) or a PNG (IHDR); None if neither."""
    if data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if not data.startswith(b"\xff\xd8"):
        return None
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return None
        marker, length = data[at + 1], struct.unpack(">H", data[at + 2:at + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2) and at + 9 <= len(data):
            height, width = struct.unpack(">HH", data[at + 5:at + 9])
            return width, height
        at += 2 + length
    return None


def image_tokens(url: str) -> int:
    if not url.startswith("data:") or "," not in url:
        raise ValueError("an image that is not a data URL")
    size = image_size(base64.b64decode(url.split(",", 1)[1]))
    if size is None:
        raise ValueError("an image that is neither JPEG nor PNG")
    width, height = (max(4, round(side / 28)) for side in size)
    return width * height + 2


def text_tokens(text: str) -> int:
    return math.ceil(len(text.encode("utf-8")) / 4)


def prompt_tokens(messages) -> int:
    total = 0
    for message in messages:
        content = message.get("content", "")
        if isinstance(content, str):
            total += text_tokens(content)
            continue
        for part in content:
            if part.get("type") == "text":
                total += text_tokens(part["text"])
            elif part.get("type") == "image_url":
                total += image_tokens(part["image_url"]["url"])
    return total


class Handler(BaseHTTPRequestHandler):
    def log_message(self, *args):
        pass

    def reply(self, status, body):
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_POST(self):
        if self.path != "/v1/chat/completions":
            return self.reply(404, {"error": {"message": "only /v1/chat/completions"}})
        try:
            request = json.loads(self.rfile.read(int(self.headers.get("content-length", "0"))))
            tokens = prompt_tokens(request["messages"])
        except (ValueError, KeyError, TypeError) as e:
            return self.reply(400, {"error": {"message": f"unreadable request: {e}"}})
        text = json.dumps(request["messages"])
        if "Reply with OK." in text:
            answer = "OK"
        elif "RISK: <integer" in text:
            answer = "RISK: 8\nWHY: every window is flagged, so that each one reaches the judge"
        else:
            answer = json.dumps({"verdict": "ok", "diagnosis": "the double answers ok to every call"})
        self.reply(200, {"choices": [{"index": 0, "finish_reason": "stop",
                                      "message": {"role": "assistant", "content": answer}}],
                         "usage": {"prompt_tokens": tokens, "completion_tokens": text_tokens(answer)}})


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, required=True)
    args = parser.parse_args()
    server = ThreadingHTTPServer(("127.0.0.1", args.port), Handler)
    print(f"listening on 127.0.0.1:{args.port}", file=sys.stderr, flush=True)
    server.serve_forever()


if __name__ == "__main__":
    main()
