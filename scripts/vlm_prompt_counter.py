#!/usr/bin/env python3
"""TEST DOUBLE of a chat-completions VLM server that measures one thing: what each prompt costs in tokens.

It answers every screening with a flag (RISK: 8) and every judge call with "ok", so every window reaches the judge
and no repair changes the conversation: the arms' conversations differ only in what their context puts in the
prompt (lessons, the 1-shot example). It reports `usage.prompt_tokens` counted from the request itself, by a
stated rule, instead of a scripted number:
  - an image: Qwen2.5-VL's (a stated proxy, not the template model's own processor): the image resized by its
    smart_resize to multiples of 28 px within [56 x 56, 12,845,056] pixels, (H/28) x (W/28) tokens, plus 2 for its
    start and end markers; the size is read from the JPEG's or PNG's header; an image that is not a data URL is
    refused (400);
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


def smart_resize(height: int, width: int, factor=28, min_pixels=56 * 56, max_pixels=12845056):
    """Qwen2.5-VL's resize: each side a multiple of `factor`, the area within [min_pixels, max_pixels]."""
    h, w = max(factor, round(height / factor) * factor), max(factor, round(width / factor) * factor)
    if h * w > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h, w = math.floor(height / beta / factor) * factor, math.floor(width / beta / factor) * factor
    elif h * w < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h, w = math.ceil(height * beta / factor) * factor, math.ceil(width * beta / factor) * factor
    return h, w


def image_tokens(url: str) -> int:
    if not url.startswith("data:") or "," not in url:
        raise ValueError("an image that is not a data URL")
    size = image_size(base64.b64decode(url.split(",", 1)[1]))
    if size is None or min(size) == 0:
        raise ValueError("an image that is neither JPEG nor PNG")
    width, height = size
    h, w = smart_resize(height, width)
    return (h // 28) * (w // 28) + 2


def text_tokens(text: str) -> int:
    return math.ceil(len(text.encode("utf-8")) / 4)


def prompt_tokens(messages) -> int:
    if not isinstance(messages, list):
        raise ValueError("messages is not a list")
    total = 0
    for message in messages:
        if not isinstance(message, dict):
            raise ValueError("a message is not an object")
        content = message.get("content", "")
        if isinstance(content, str):
            total += text_tokens(content)
            continue
        if not isinstance(content, list):
            raise ValueError("a message's content is neither text nor a list of parts")
        for part in content:
            if not isinstance(part, dict):
                raise ValueError("a content part is not an object")
            if part.get("type") == "text":
                if not isinstance(part.get("text"), str):
                    raise ValueError("a text part without text")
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
            length = int(self.headers.get("content-length", "0"))
            if not 0 <= length <= 64 << 20:
                raise ValueError(f"content-length {length}")
            request = json.loads(self.rfile.read(length))
            tokens = prompt_tokens(request["messages"])
        except (ValueError, KeyError, TypeError, AttributeError) as e:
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
